# Lockstep reply to SimReset: the reset observation (step 0).
uint32 env_index
# seed the episode was reset with
uint64 seed
# environment id with its version, e.g. CarRacing-dropj-v1
string env_id
# the observation frame (rgb8; CR 84x84, OCR 128x128)
sensor_msgs/Image obs
# car state after the reset (step 0, zero action)
CarTelemetry telemetry
