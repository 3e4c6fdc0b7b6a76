# World model reply to WmDecode.
# SHA-256 of the weights that answered
string model_hash
uint32 count
# frame side in pixels
uint32 size_px
# count frames, rgb8 HWC, size_px * size_px * 3 bytes each, back to back
uint8[] rgb
