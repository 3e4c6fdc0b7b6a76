# Request to the feedback broker's labels-all queryable: committed labels after a label id, in
# label_id order. A trainer reads the whole set by asking again from each reply's last_label_id
# until more is false.
# only labels with label_id > after_label_id (0: from the first)
uint64 after_label_id
# at most this many labels in the reply (the broker may send fewer; 0: the broker's default)
uint32 max_labels
