"""Progress bars into a log file draw a line at an interval, not a redraw per update."""

import io

from bus.progress import REDIRECTED_INTERVAL_S, bar


def test_a_redirected_bar_draws_only_its_first_and_last_state() -> None:
    log = io.StringIO()
    with bar(total=1000, file=log, unit="step") as b:
        assert b.mininterval == REDIRECTED_INTERVAL_S
        for _ in range(1000):
            b.update(1)
            b.set_postfix(success="0.50", refresh=False)
    draws = [d for d in log.getvalue().replace("\n", "\r").split("\r") if d.strip()]
    assert len(draws) <= 3, draws  # the start, the end (and the close)
    assert "1000/1000" in draws[-1] and "success=0.50" in draws[-1]


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_a_terminal_bar_keeps_tqdms_defaults() -> None:
    with bar(total=10, file=Terminal()) as b:
        assert b.mininterval == 0.1
