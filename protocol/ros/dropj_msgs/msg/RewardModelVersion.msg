# Which reward model a reward trainer has trained last, so MPC and the feedback broker load the
# same weights in-process (published after every retraining and periodically).
std_msgs/Header header
# SHA-256 of the checkpoint's weights file (reward-model.safetensors)
string content_hash
# checkpoint directory as the trainer wrote it
string checkpoint
# pref (the preference ensemble) or sparse (the sparse-label classifier)
string kind
# SHA-256 content hash of the world model whose states the model reads
string wm_hash
# width of one input row (547 Car Racing, 2115 Obstacle Car Racing)
uint32 dim
# labels trained on, and the last label_id among them
uint64 label_count
uint64 last_label_id
# labels refused since the trainer started (another world model or width, bad values)
uint64 labels_refused
# held-out figures (pref: DROP argmax and DROPe with-equal accuracy; sparse: validation
# accuracy in heldout_argmax_accuracy); -1 when not measured
float32 heldout_argmax_accuracy
float32 heldout_equal_accuracy
# the manifest's metrics and training configuration, as JSON
string metrics_json
string train_json
