"""Robot models, one per folder (Menagerie style)."""
