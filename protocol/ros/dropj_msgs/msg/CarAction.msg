# One control command for a car of the simulator (or a robot behind the ROS 2 bridge).
# steer: unitless, -1..1, +1 = full right
float32 steer
# gas: unitless, 0..1 (pedal position)
float32 gas
# brake: unitless, 0..1 (>= 0.9 locks the wheels)
float32 brake
