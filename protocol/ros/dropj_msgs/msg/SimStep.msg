# Lockstep request: apply one action to one environment and advance one step (20 ms).
uint32 env_index
CarAction action
