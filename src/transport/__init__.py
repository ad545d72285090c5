"""Moving and keeping messages (VDA 5050 over Zenoh, MCAP records). Knows nothing of planning."""
