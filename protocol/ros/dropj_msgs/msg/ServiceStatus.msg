# Health of one service process, published periodically and served on its status key.
std_msgs/Header header
string service
string instance
# operating-system process id
uint32 pid
# dropj protocol version spoken by this process
uint16 protocol_version
# seconds since the process started
float64 uptime_secs
# messages handled, messages dropped as malformed, messages from another protocol version
uint64 received
uint64 malformed
uint64 version_mismatch
