# Car state published by the simulator once per step.
std_msgs/Header header
# environment instance index within the simulator process
uint32 env_index
# step index within the episode, 0 after reset
uint32 step
# hull position in world units (playfield is +-333.33)
float32 x
float32 y
# hull heading in rad, counter-clockwise positive
float32 heading_rad
# norm of the hull's linear velocity, world units per second
float32 speed_mps
# the action that was applied on this step
CarAction action
# step reward: -1, 0 or +10
float32 reward
# true when the car is off-road (grass or kerb) after this step
bool off_road
# number of track tiles visited so far, and tiles on the track
uint32 tiles_visited
uint32 tiles_total
