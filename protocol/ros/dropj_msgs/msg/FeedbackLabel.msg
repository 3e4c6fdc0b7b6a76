# One committed label from the feedback broker: the answer as mu (or a sparse class reward), the
# references into D, and the model input rows themselves, so a reward trainer needs no access to D.
uint8 KIND_PREF=0
uint8 KIND_SPARSE=1
# commit time
std_msgs/Header header
# the store's id of this label: unique, increasing in commit order
uint64 label_id
# the query it answers (a re-answered query gets a new label_id; the latest one stands)
string query_id
# labelling protocol: drop, drope, dropj, dropj-multi or sparse
string protocol
# who answered (a person's id or a synthetic labeller's)
string labeller
# P(side a preferred over side b), in [0, 1], never NaN (pref; 0 for sparse)
float32 mu
# KIND_PREF or KIND_SPARSE
uint8 kind
# side a (the left clip; the transition for sparse) and side b (empty for sparse)
LabelSegment segment_a
LabelSegment segment_b
# SHA-256 content hash of the world model whose states the rows hold
string wm_hash
# rows per side: k (20 in the paper) for pref, 1 for sparse
uint32 k
# width of one row: z + c + h + 3 (547 for Car Racing, 2115 for Obstacle Car Racing)
uint32 dim
# pref: k rows of [z | c | h | a_scaled] per side, row-major (k * dim values each)
# sparse: rows_a is the one row [z | c | h | a_raw] of (s_{t-1}, a_{t-1}); rows_b is empty
float32[] rows_a
float32[] rows_b
# sparse class reward: -1 (grass/kerb), 0 (road) or 10 (new tile); 0 for pref
float32 reward
