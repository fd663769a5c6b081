"""Robot models, one per folder (Menagerie style)."""

from pathlib import Path

OPENBOT_XML = Path(__file__).parent / "openbot" / "openbot.xml"
