# What a recorder is doing: the reply to a RecorderCommand, and published on <recorder base>/state.
std_msgs/Header header
# true while messages are being written
bool recording
# file being written (empty when stopped)
string file
# files finished so far by this process
uint32 files_finished
# messages written to the current file, and by this process in total
uint64 file_messages
uint64 total_messages
# bytes of the current file on disk so far
uint64 file_bytes
# messages lost before the recorder (gaps in per-publisher sequence numbers), total
uint64 drops
# samples not recorded: unknown type, other protocol version, or excluded while stopped
uint64 skipped
# human-readable outcome of the command (empty when published periodically)
string message
