"""The mcem_msgs messages: their CDR bytes (:mod:`.cdr`, fast encoders and decoders of the
hot-path messages) and the one conversion to and from the pure types (:mod:`.msgs`).

Belongs here: what a field of a message means. It imports the layers below (core, learning,
control); the message classes and rclpy only inside functions that need them."""
