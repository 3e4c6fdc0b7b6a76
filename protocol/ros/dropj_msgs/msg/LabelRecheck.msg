# A reward trainer asks the feedback broker to have a query answered again: the ensemble's
# predicted labels disagree with the answer (the paper's answer-error rule: accept when
# |mu - mu_hat_mean| <= tau_mean and mu_hat_std <= tau_std).
std_msgs/Header header
# the label judged and the query it answered
uint64 label_id
string query_id
string labeller
# the answer's mu, the members' mean and (population) standard deviation of sigma(R_a - R_b)
float32 mu
float32 mu_hat_mean
float32 mu_hat_std
# the thresholds applied
float32 tau_mean
float32 tau_std
# content hash of the reward model that judged it
string reward_hash
