# World model request: decode latents to frames.
# number of latents
uint32 count
# count * z_dim values, row-major
float32[] z
