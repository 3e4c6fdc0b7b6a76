# Where a labelled segment lies in the dream dataset D (a reference, for provenance: the label
# itself carries the rows, so a trainer needs no access to D).
# D file name (e.g. dream-0007.mcap), as the broker read it
string file
# episode index within that file
uint32 episode
# first step of the segment within the episode
uint32 start
# number of steps (k for a preference side, 1 for a sparse transition)
uint32 length
