# Diagnostics round trip: a probe sends a Ping, the responder answers with the same fields.
uint64 seq
# sender clock in nanoseconds (monotonic, sender's own epoch)
uint64 sent_ns
# opaque payload to measure bandwidth
uint8[] payload
