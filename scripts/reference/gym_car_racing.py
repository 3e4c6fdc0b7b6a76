"""Steps per second of gymnasium CarRacing-v3 with state_pixels frames: the reference that
`cargo bench -p dropj-simulator --bench env_steps` runs and divides by, with the bench's action
pattern. Usage: python3 scripts/reference/gym_car_racing.py [steps]. Needs gymnasium + box2d +
pygame (`make bench-deps`). Prints one line: `... N steps/s, reset M ms`."""
import os, sys, time
os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
import numpy as np
import gymnasium as gym

n = int(sys.argv[1]) if len(sys.argv) > 1 else 2000
env = gym.make("CarRacing-v3", render_mode="state_pixels", continuous=True)
env.reset(seed=0)
busy = 0.0
i = 0
while i < n:
    t = time.perf_counter()
    done = False
    while i < n and not done:
        a = np.array([np.sin(i * 0.05) * 0.6, 0.8 if i % 9 < 6 else 0.0, 0.8 if i % 50 == 0 else 0.0], dtype=np.float32)
        _, _, term, trunc, _ = env.step(a)
        done = term or trunc
        i += 1
    busy += time.perf_counter() - t
    if done:
        env.reset()
t = time.perf_counter()
for s in range(10):
    env.reset(seed=s)
reset_ms = (time.perf_counter() - t) * 100
print(f"gymnasium {gym.__version__} CarRacing-v3 state_pixels: {n / busy:.1f} steps/s, reset {reset_ms:.1f} ms")
