"""Expected bytes for `preprocess/src/lib.rs`'s Pillow tests: run with Pillow and numpy,
`python3 preprocess/golden/make_golden.py`, and paste the printed values into the tests.

The test image (`pattern`) is runs of flat colour (exact black among them, as in rendered
frames) between noise; the Rust tests build the same image. Values were made with Pillow 13.0.
"""
import numpy as np
from PIL import Image
def pattern(w,h):
    a=np.zeros((h,w,3),dtype=np.uint8)
    for y in range(h):
        for x in range(w):
            if (x//7 + y//5) % 3 == 0:
                px = [0,0,0] if (x//7) % 2 == 0 else [(x//7*40)%256, (y//5*60)%256, 200]
            else:
                px = [(x*31 + y*17 + c*71 + (x*y) % 13 * 11) % 256 for c in range(3)]
            a[y,x]=px
    return a
def fnv(b):
    h=0xcbf29ce484222325
    for x in bytes(b):
        h ^= x; h = (h*0x100000001b3) & 0xffffffffffffffff
    return h
def rs(a,ow,oh):
    return np.asarray(Image.fromarray(a).resize((ow,oh), Image.LANCZOS))
small=rs(pattern(13,11),5,17)
print("SMALL", ", ".join(str(int(v)) for v in small.reshape(-1)))
for (w,h,ow,oh) in [(96,96,64,64),(84,84,128,100),(84,84,64,64),(40,30,40,21)]:
    o=rs(pattern(w,h),ow,oh)
    print(w,h,ow,oh, hex(fnv(o.tobytes())))
# car racing: crop rows 0..84, resize to 84x84, black -> white
a=pattern(96,96)[:84]
o=rs(a,84,84).copy()
m=(o==0).all(axis=2); o[m]=255
print("CR", hex(fnv(o.tobytes())), int(m.sum()))
