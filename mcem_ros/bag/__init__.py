"""Episodes to rosbag2 MCAP and back: typestore, writer, tolerant reader, reconstruction, info."""
