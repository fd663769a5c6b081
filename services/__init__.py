"""The services of the fleet, one process each."""
