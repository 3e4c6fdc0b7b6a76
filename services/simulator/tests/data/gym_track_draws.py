"""For seeds 0..N-1: gymnasium CarRacing-v3's uniform draws during track generation and the
resulting tile count. Output CSV: seed,n_tiles,attempts,draws (";"-separated).
Made tests/data/gym_track_draws_300.csv with gymnasium 1.4.0, Box2D 2.3.10, numpy 2.4.6:
  python3 gym_track_draws.py 300 gym_track_draws_300.csv
"""
import os, sys
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
import gymnasium as gym
n = int(sys.argv[1]) if len(sys.argv) > 1 else 300
out = sys.argv[2] if len(sys.argv) > 2 else "track_draws.csv"
env = gym.make("CarRacing-v3", render_mode=None, continuous=True)
u = env.unwrapped
orig_create = u._create_track
log = {"draws": [], "attempts": 0}
class Proxy:
    def __init__(self, rng): self.rng = rng
    def uniform(self, lo, hi):
        v = self.rng.uniform(lo, hi)
        log["draws"].append(float(v))
        return v
def create():
    log["attempts"] += 1
    rng = u._np_random
    u._np_random = Proxy(rng)
    try:
        return orig_create()
    finally:
        u._np_random = rng
u._create_track = create
with open(out, "w") as f:
    f.write("seed,n_tiles,attempts,draws\n")
    for s in range(n):
        log["draws"], log["attempts"] = [], 0
        env.reset(seed=s)
        f.write(f"{s},{len(u.track)},{log['attempts']},{';'.join(repr(d) for d in log['draws'])}\n")
print("wrote", out)
