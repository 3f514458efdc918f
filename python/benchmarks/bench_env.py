"""Env steps per second from Python (one core): the vector env with 64 environments on
`crossing` with random actions, the single env's step(), and the per-step Python overhead
(the same batched steps run entirely in Rust, minus the Python call).

    python python/benchmarks/bench_env.py [--envs 64] [--steps 20000] [--repeats 5]

Random actions are drawn once (a pool of 256 batches, cycled) so that numpy's sampling is
not timed. Each figure is the best of --repeats samples: on a shared machine the best is the
least disturbed one.
"""

import argparse
import time

import numpy as np

import cppo


def best_rate(fn, work, repeats):
    best = 0.0
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        best = max(best, work / (time.perf_counter() - t))
    return best


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--envs", type=int, default=64)
    ap.add_argument("--steps", type=int, default=20000, help="batched steps per sample")
    ap.add_argument("--single-steps", type=int, default=200000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--scenario", default="crossing")
    a = ap.parse_args()

    rng = np.random.default_rng(0)
    n = a.envs
    pool = rng.uniform(-1, 1, (256, n, 4)).astype(np.float32)
    venv = cppo.make_vec(n, a.scenario)
    venv.reset(seed=0)

    def python_loop():
        step = venv.step
        for t in range(a.steps):
            step(pool[t & 255])

    vec_rate = best_rate(python_loop, a.steps * n, a.repeats)
    rust_rate = best_rate(lambda: venv._step_repeat(pool, a.steps), a.steps * n, a.repeats)
    per_call_py = n / vec_rate
    per_call_rust = n / rust_rate

    env = cppo.make(a.scenario)
    env.reset(seed=0)
    single_pool = rng.uniform(-1, 1, (4096, 4)).astype(np.float32)

    def single_loop():
        step, reset = env.step, env.reset
        for t in range(a.single_steps):
            _, _, term, trunc, _ = step(single_pool[t & 4095])
            if term or trunc:
                reset()

    single_rate = best_rate(single_loop, a.single_steps, a.repeats)

    print(f"cppo {cppo.VERSION}, scenario {a.scenario}, best of {a.repeats} samples, one core")
    print(f"vector env, {n} envs, step() from Python: {vec_rate / 1e6:.2f} M env steps/s "
          f"({per_call_py * 1e6:.1f} us per step call)")
    print(f"same steps entirely in Rust:             {rust_rate / 1e6:.2f} M env steps/s "
          f"({per_call_rust * 1e6:.1f} us per batch)")
    print(f"per-step Python overhead: {(per_call_py - per_call_rust) * 1e6:.1f} us per step call "
          f"({(per_call_py - per_call_rust) / n * 1e9:.0f} ns per env step, "
          f"{100 * (1 - vec_rate / rust_rate):.0f} % of the time)")
    print(f"single env, step() + reset on episode end: {single_rate / 1e3:.0f} k steps/s "
          f"({1e6 / single_rate:.2f} us per step)")


if __name__ == "__main__":
    main()
