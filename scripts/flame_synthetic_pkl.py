#!/usr/bin/env python3
"""Write a small synthetic FLAME-like pickle with the keys and object types of FLAME 2020's
`generic_model.pkl` (chumpy `Ch` arrays, a scipy CSC `J_regressor`, numpy arrays, protocol 2),
for testing scripts/flame_convert.py without the real (licensed) model. Values follow closed-form
formulas that engine/tests/rig_flame_convert.rs recomputes.

    python3 scripts/flame_synthetic_pkl.py out.pkl [--vertices 60] [--drop KEY]
"""

import argparse
import pickle
import sys
import types

import numpy as np

SHAPE, EXPR, JOINTS = 300, 100, 5


def fake_module(name):
    m = types.ModuleType(name)
    sys.modules[name] = m
    return m


# chumpy is not installed (it does not build on current Python); pickle needs the class to live
# in `chumpy.ch` under the name `Ch`, as in FLAME's pickle.
fake_module("chumpy")
_ch = fake_module("chumpy.ch")


class Ch:
    def __init__(self, x):
        self.x = x
        self._dirty_vars = set()
        self._itr = None

    def __getstate__(self):
        return {"x": self.x, "_dirty_vars": self._dirty_vars, "_itr": self._itr}


Ch.__module__ = "chumpy.ch"
_ch.Ch = Ch


def csc(dense):
    try:
        import scipy.sparse

        return scipy.sparse.csc_matrix(dense)
    except ImportError:
        pass
    # Without scipy: an object pickled like scipy's csc_matrix (module, name and __dict__).
    for parent in ("scipy", "scipy.sparse"):
        sys.modules.get(parent) or fake_module(parent)
    mod = sys.modules.get("scipy.sparse.csc") or fake_module("scipy.sparse.csc")
    csc_matrix = type("csc_matrix", (), {"__module__": "scipy.sparse.csc"})
    mod.csc_matrix = csc_matrix
    m = csc_matrix()
    data, indices, indptr = [], [], [0]
    for c in range(dense.shape[1]):
        for r in range(dense.shape[0]):
            if dense[r, c] != 0:
                data.append(dense[r, c])
                indices.append(r)
        indptr.append(len(data))
    m.__dict__.update({"_shape": dense.shape, "maxprint": 50, "data": np.array(data), "indices": np.array(indices, dtype=np.int32), "indptr": np.array(indptr, dtype=np.int32)})
    return m


def arrays(n):
    i = np.arange(n)[:, None, None].astype(np.float64)
    c = np.arange(3)[None, :, None].astype(np.float64)
    v_template = 0.1 * np.sin(0.37 * i[:, :, 0] + 1.3 * c[:, :, 0])
    k = np.arange(SHAPE + EXPR)[None, None, :].astype(np.float64)
    shapedirs = 0.001 * np.cos(0.11 * i + 0.7 * c + 0.05 * k)
    p = np.arange(9 * (JOINTS - 1))[None, None, :].astype(np.float64)
    posedirs = 0.002 * np.sin(0.05 * i + 0.3 * c + 0.17 * p)
    jreg = np.zeros((JOINTS, n))
    for j in range(JOINTS):
        for m in range(4):
            jreg[j, (7 * j + m) % n] += 0.25
    w = np.array([[((a + b) % 5) + 1.0 for b in range(JOINTS)] for a in range(n)])
    w /= w.sum(axis=1, keepdims=True)
    return v_template, shapedirs, posedirs, jreg, w


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--vertices", type=int, default=60)
    ap.add_argument("--drop", action="append", default=[])
    a = ap.parse_args()
    v, sd, pd, jr, w = arrays(a.vertices)
    model = {
        "v_template": Ch(v),
        "shapedirs": Ch(sd),
        "posedirs": pd,
        "J_regressor": csc(jr),
        "weights": w,
        "kintree_table": np.array([[4294967295, 0, 1, 1, 1], [0, 1, 2, 3, 4]], dtype=np.int64),
        "J": jr @ v,
        "f": np.array([[0, 1, 2], [1, 2, 3]], dtype=np.uint32),
        "bs_style": "lbs",
        "bs_type": "lrotmin",
    }
    for k in a.drop:
        del model[k]
    with open(a.out, "wb") as f:
        pickle.dump(model, f, protocol=2)


if __name__ == "__main__":
    main()
