"""Output sinks: MCAP recorder, Foxglove bridge, 3D view and its proxy."""
