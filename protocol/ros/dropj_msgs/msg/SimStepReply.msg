# Lockstep reply to SimStep.
uint32 env_index
# step reward: -1, 0 or +10
float32 reward
# the task ended (out of the playfield, lap complete) / the time limit cut the episode
bool terminated
bool truncated
# empty while the episode goes on, else out_of_playfield, lap_complete or time_limit
string end_reason
# per-step flags of the paper: new tile on road, off-road/out, first chuckhole touch, first car hit
bool succ
bool crash
bool chuck
bool car
# the observation after the step
sensor_msgs/Image obs
# car state after the step
CarTelemetry telemetry
# episode metrics so far (kind END when the episode ended on this step)
EpisodeEvent episode
