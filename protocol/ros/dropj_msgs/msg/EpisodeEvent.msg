# Marks the start or the end of an episode of one environment instance.
# The span between a START and an END of the same env_index is one episode of a recording.
uint8 START=0
uint8 END=1
std_msgs/Header header
uint8 kind
uint32 env_index
# environment id with its version, e.g. CarRacing-dropj-v1
string env_id
# seed the episode was reset with
uint64 seed
# number of steps taken (0 on START)
uint32 steps
# end reason (empty on START): out_of_playfield, lap_complete, time_limit, aborted
string end_reason
# episode metrics (0 on START)
float32 episode_return
float32 grass_rate
float32 chuckhole_rate
float32 car_rate
uint32 tiles_visited
