# Lockstep request: start a new episode in one environment of a simulator.
# environment instance index within the simulator process (0 .. envs-1)
uint32 env_index
# reseed with `seed` when true; otherwise continue the env's seed stream
bool has_seed
uint64 seed
