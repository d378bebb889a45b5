"""Wire messages, binary frames, the hub, the map stream and the /ws endpoint."""
