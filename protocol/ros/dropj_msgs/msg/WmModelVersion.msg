# Which world model a world-model service serves, so other processes load the same weights.
std_msgs/Header header
# SHA-256 of the checkpoint's weights file (world-model.safetensors)
string content_hash
# checkpoint directory as the service was given it
string checkpoint
# architecture preset name (quick, cr, ocr)
string preset
# the checkpoint manifest's architecture, training config and metrics, as JSON
string arch_json
string train_json
string metrics_json
# requests answered and refused since the service started
uint64 answered
uint64 refused
