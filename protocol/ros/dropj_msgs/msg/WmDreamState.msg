# World model reply to WmDreamReset and WmDreamStep: the dream state and its decoded frame.
# SHA-256 of the weights that answered
string model_hash
string session
# steps since the session's reset (0 on reset)
uint32 step
# dream state s = [z | c | h]: latent (z_dim), LSTM cell and hidden state (hidden units each)
float32[] z
float32[] c
float32[] h
# the decoded frame of z: rgb8 HWC, size_px * size_px * 3 bytes
uint32 size_px
uint8[] frame
