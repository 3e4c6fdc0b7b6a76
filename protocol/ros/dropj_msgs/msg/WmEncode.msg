# World model request: encode frames to latents (posterior mean and log-variance).
# number of frames
uint32 count
# frame side in pixels; must be the model's input size (84 for quick/cr, 128 for ocr)
uint32 size_px
# count frames, rgb8 HWC, size_px * size_px * 3 bytes each, back to back
uint8[] rgb
