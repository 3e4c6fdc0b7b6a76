# World model request: start (or restart) a dream session from a seed frame or a latent.
# session id chosen by the caller (1..64 chars); resetting an existing id replaces it
string session
# seed frame: rgb8 HWC of size_px * size_px (leave empty and give z instead)
uint32 size_px
uint8[] frame
# seed latent of z_dim values (used when frame is empty); the LSTM state starts at zero
float32[] z
# how the next latent is made: 0 = sharpened mixture mean (planning), 1 = sampled (dream play)
uint8 mode
# mixture temperature tau (> 0; 0.1 for planning, 1.0 for dream play)
float32 temperature
# seed of the session's sampler (mode 1)
uint64 seed
