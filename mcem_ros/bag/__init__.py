"""Episodes to rosbag2 MCAP and back: the typestore (:mod:`.types`), the writer, the tolerant
reader, the reconstruction of episodes, ``mcem bag info`` and the offline update
(``mcem offline``).

Belongs here: anything that reads or writes a bag. It imports core, learning, control and
interfaces, never the nodes; rclpy only in :mod:`.export` (serializing episodes)."""
