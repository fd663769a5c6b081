"""The online learner's promotion rule: a one-sided sign test on the held-out worlds that the new
and the live version decide differently."""

import pytest

from services.learner.online import Heldout, improves


def held(successes: str) -> Heldout:
    return Heldout({}, tuple(c == "1" for c in successes))


@pytest.mark.parametrize(("new", "live", "promoted"), [
    ("1100", "1100", False),                  # the same worlds: no evidence
    ("11111" + "0" * 15, "0" * 20, True),     # 5 wins, no loss: p = 1/32
    ("1" * 14 + "0" * 6, "0" * 14 + "1" * 6, True),   # 14 wins, 6 losses: p = 0.058
    ("1" * 13 + "0" * 7, "0" * 13 + "1" * 7, False),  # 13 wins, 7 losses: p = 0.13
    ("0" * 10 + "1" * 5, "1" * 10 + "0" * 5, False),  # more losses than wins
])
def test_a_version_is_promoted_on_significantly_more_wins_than_losses(new: str, live: str, promoted: bool) -> None:
    assert improves(held(new), held(live), 0.1) is promoted


def test_the_level_is_the_configs() -> None:
    four = held("1111" + "0" * 16), held("0" * 20)  # 4 wins, no loss: p = 1/16
    assert improves(*four, 0.1) and not improves(*four, 0.05)


def test_versions_on_different_worlds_cannot_be_compared() -> None:
    with pytest.raises(ValueError):
        improves(held("11"), held("110"), 0.1)


def test_paired_counts_the_worlds_only_one_policy_wins() -> None:
    from services.learner.evaluate import paired, sign_test

    assert paired([1, 1, 0, 0], [0, 1, 1, 0]) == {"wins": 1, "losses": 1, "p_better": 0.75}
    assert sign_test(3, 0) == 1 / 8 and sign_test(0, 0) == 1.0
