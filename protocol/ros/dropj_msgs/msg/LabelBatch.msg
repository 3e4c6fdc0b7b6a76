# Reply of the feedback broker's labels-all queryable: a page of committed labels, in label_id order.
std_msgs/Header header
FeedbackLabel[] labels
# label_id of the last label in this page (the request's after_label_id when the page is empty)
uint64 last_label_id
# true when committed labels after last_label_id remain: ask again from last_label_id
bool more
# committed labels in the store at the time of the reply
uint64 total
