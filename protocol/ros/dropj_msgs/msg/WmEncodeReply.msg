# World model reply to WmEncode.
# SHA-256 of the weights that answered (as on the model-version topic)
string model_hash
uint32 count
# latent dimension d
uint32 z_dim
# posterior means, count * z_dim values, row-major
float32[] mu
# posterior log-variances, count * z_dim values, row-major
float32[] log_var
