"""The fleet gateway: users and their robots, recording requests and claims, episode ingest, stats."""
