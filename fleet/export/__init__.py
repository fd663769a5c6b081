"""`fleet export`: the site's data in formats other tools open.

- `source`: the accepted episodes and their recordings, from a data folder or over the bus.
- `foxglove`: recordings and journals as MCAP files that Foxglove opens (its well-known schemas).
- `lerobot`: recordings as a LeRobot v3.0 data set for imitation learning tools.
"""
