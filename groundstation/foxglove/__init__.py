"""`groundstation foxglove`: the live view for Foxglove (its own process, fed by the telemetry over Zenoh).

`live.py`: `LiveView` (telemetry -> Foxglove messages), `run_live_view` (the process: Zenoh in, foxglove-sdk's
WebSocket server out), `spawn_live_view`. The messages themselves are built by groundstation.logs.foxglove_schemas, which the
flight log's writer uses too, so a live flight and a recorded one look the same in Foxglove (docs/foxglove.md).
"""
