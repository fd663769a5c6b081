"""Recordings made outside the fleet, converted to its recording format (bus/recording.py) and filed
as a worker's through the site's own flow (a request, a claim, an upload): `fleet import`.

`openbot`: the OpenBot Android app's data collection (its folder layout and logs); `filing`: the
request, claims and uploads, as a worker's robot makes them (docs/import.md).
"""
