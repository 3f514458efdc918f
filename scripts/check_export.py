#!/usr/bin/env python3
"""Checks an exported policy with independent runtimes against the Rust policy.

Usage: check_export.py DIR [--tol-action T] [--tol-rpm T]

DIR holds what `cppo export --format onnx,json --test-vectors N --out DIR` wrote:
cppo_policy.onnx (run by onnxruntime), cppo_policy.json (run by the numpy-only snippet of the
README's "Export and deployment" section, taken from README.md itself) and test_vectors.csv (observations from rollouts with the Rust policy's mean actions and
RPMs). Prints one line per runtime with the maximum errors:

  action_max_abs = max |y - y_rust| over all action entries (actions live in about [-1, 1]),
  action_max_rel = max |y - y_rust| / max(|y_rust|, 1e-2),
  rpm_max_rel    = max |rpm - rpm_rust| / rpm_rust,

and exits 1 if action_max_abs > --tol-action or rpm_max_rel > --tol-rpm.
"""
import argparse
import csv
import os
import sys

import numpy as np


def load_vectors(path):
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    header, body = rows[0], np.array(rows[1:], dtype=np.float64)
    col = {name: i for i, name in enumerate(header)}
    a0, r0 = col["action_0"], col["rpm_0"]
    obs = body[:, 2:a0].astype(np.float32)
    return obs, body[:, a0:a0 + 4], body[:, r0:r0 + 4]


def readme_snippet_policy(model_path):
    """The README's numpy-only snippet, executed as written (only the file name replaced)."""
    readme = open(os.path.join(os.path.dirname(__file__), "..", "README.md")).read()
    section = readme[readme.index("## Export and deployment"):]
    start = section.index("```python\n") + len("```python\n")
    code = section[start:section.index("```", start)]
    assert '"export/cppo_policy.json"' in code, "the README snippet no longer reads export/cppo_policy.json"
    scope = {}
    exec(code.replace('"export/cppo_policy.json"', repr(model_path)), scope)
    return scope["policy"]


def errors(a, rpm, a_ref, rpm_ref):
    d = np.abs(a.astype(np.float64) - a_ref)
    rel = d / np.maximum(np.abs(a_ref), 1e-2)
    rpm_rel = np.abs(rpm.astype(np.float64) - rpm_ref) / rpm_ref
    return float(d.max()), float(rel.max()), float(rpm_rel.max())


def main():
    p = argparse.ArgumentParser()
    p.add_argument("dir")
    p.add_argument("--tol-action", type=float, default=1e-5)
    p.add_argument("--tol-rpm", type=float, default=1e-6)
    args = p.parse_args()
    obs, a_ref, rpm_ref = load_vectors(f"{args.dir}/test_vectors.csv")
    results = {}

    import onnxruntime as ort

    sess = ort.InferenceSession(f"{args.dir}/cppo_policy.onnx", providers=["CPUExecutionProvider"])
    names = [o.name for o in sess.get_outputs()]
    assert [i.name for i in sess.get_inputs()] == ["obs"], sess.get_inputs()
    assert names == ["action", "rpm"], names
    a, rpm = sess.run(names, {"obs": obs})
    results[f"onnxruntime {ort.__version__}"] = errors(a, rpm, a_ref, rpm_ref)

    a, rpm = readme_snippet_policy(f"{args.dir}/cppo_policy.json")(obs.astype(np.float64))
    results[f"numpy {np.__version__} (JSON, README snippet, float64)"] = errors(a, rpm, a_ref, rpm_ref)

    ok = True
    for name, (e_abs, e_rel, e_rpm) in results.items():
        good = e_abs <= args.tol_action and e_rpm <= args.tol_rpm
        ok &= good
        print(f"{name}: n={len(obs)} action_max_abs={e_abs:.3e} action_max_rel={e_rel:.3e} "
              f"rpm_max_rel={e_rpm:.3e} {'ok' if good else 'FAILED'}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
