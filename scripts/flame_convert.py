#!/usr/bin/env python3
"""Convert a licensed FLAME model (FLAME 2020 / 2023 `generic_model.pkl` / `flame2023.pkl`) to
the safetensors file facecast reads (`facecast stream --flame FILE`, engine/src/rig/flame_model.rs).

FLAME is not facecast's to ship: register at https://flame.is.tue.mpg.de, accept its licence,
download the model, then run

    python3 scripts/flame_convert.py generic_model.pkl flame.safetensors

Needs only numpy. The pickle holds chumpy objects and a scipy sparse matrix; both are read
through small stand-in classes, so neither chumpy nor scipy has to be installed, and only the
classes a FLAME pickle uses are allowed (the pickle cannot run other code).

Written tensors (float32 unless noted): v_template [N,3], shapedirs [N,3,Ks] (identity),
exprdirs [N,3,Ke] (expression), posedirs [N,3,36], J_regressor [J,N], weights [N,J],
parents [J] (int64, -1 for the root).
"""

import argparse
import json
import pickle
import struct
import sys

import numpy as np


class ChumpyStandIn:
    """Whatever chumpy object the pickle holds; keeps its state (the array is in `x`)."""

    def __init__(self, *args, **kwargs):
        self._args = args

    def __setstate__(self, state):
        self._state = state


class SparseStandIn:
    """A scipy.sparse matrix (csc, csr or coo) as pickled: its __dict__ holds the arrays."""

    kind = "csc"

    def __init__(self, *args, **kwargs):
        self._args = args

    def __setstate__(self, state):
        self._state = state


def sparse_class(name):
    kind = name.split("_")[0]
    if kind not in ("csc", "csr", "coo"):
        raise ConversionError(f"unsupported sparse matrix class scipy.sparse.{name}")
    return type(name, (SparseStandIn,), {"kind": kind})


class ConversionError(Exception):
    pass


ALLOWED_BUILTINS = {"object", "set", "frozenset", "dict", "list", "tuple", "slice", "complex", "bytearray"}


class FlameUnpickler(pickle.Unpickler):
    def find_class(self, module, name):
        if module.startswith("chumpy"):
            return ChumpyStandIn
        if module.startswith("scipy.sparse"):
            return sparse_class(name)
        if module in ("copy_reg", "copyreg") and name in ("_reconstructor", "__newobj__", "__newobj_ex__"):
            return super().find_class("copyreg", name)
        if module == "_codecs" and name == "encode":
            # Python 3 pickles of numpy buffers at protocol 2 go through _codecs.encode (latin1).
            return super().find_class(module, name)
        if module in ("__builtin__", "builtins") and name in ALLOWED_BUILTINS:
            return super().find_class("builtins", name)
        if module.split(".")[0] == "numpy":
            return super().find_class(module, name)
        raise ConversionError(f"the pickle asks for {module}.{name}, which a FLAME model does not use; refusing to load it")


def as_array(obj, key):
    if isinstance(obj, np.ndarray):
        return obj
    if isinstance(obj, ChumpyStandIn):
        st = getattr(obj, "_state", None)
        if isinstance(st, dict) and isinstance(st.get("x"), np.ndarray):
            return st["x"]
        # Other chumpy versions: the one array in the state, if there is exactly one.
        arrays = [v for v in st.values() if isinstance(v, np.ndarray)] if isinstance(st, dict) else []
        if len(arrays) == 1:
            return arrays[0]
        for a in getattr(obj, "_args", ()):
            if isinstance(a, np.ndarray):
                return a
        keys = sorted(st.keys()) if isinstance(st, dict) else type(st).__name__
        raise ConversionError(f"`{key}`: chumpy object without an array in `x` (state: {keys})")
    if isinstance(obj, SparseStandIn):
        st = getattr(obj, "_state", None)
        if not isinstance(st, dict):
            raise ConversionError(f"`{key}`: sparse matrix without a state dict")
        shape = st.get("_shape", st.get("shape"))
        if shape is None:
            raise ConversionError(f"`{key}`: sparse matrix without a shape")
        rows, cols = int(shape[0]), int(shape[1])
        dense = np.zeros((rows, cols), dtype=np.float64)
        data = np.asarray(st["data"], dtype=np.float64)
        if obj.kind == "coo":
            np.add.at(dense, (np.asarray(st["row"]), np.asarray(st["col"])), data)
            return dense
        indices, indptr = np.asarray(st["indices"]), np.asarray(st["indptr"])
        outer = cols if obj.kind == "csc" else rows
        if len(indptr) != outer + 1:
            raise ConversionError(f"`{key}`: sparse indptr has {len(indptr)} entries for {outer} {'columns' if obj.kind == 'csc' else 'rows'}")
        for o in range(outer):
            for p in range(indptr[o], indptr[o + 1]):
                if obj.kind == "csc":
                    dense[indices[p], o] += data[p]
                else:
                    dense[o, indices[p]] += data[p]
        return dense
    raise ConversionError(f"`{key}` is a {type(obj).__name__}, not an array")


def load_flame(path):
    with open(path, "rb") as f:
        # FLAME 2020 was pickled by Python 2: latin1 decodes its numpy buffers byte for byte.
        data = FlameUnpickler(f, encoding="latin1").load()
    if not isinstance(data, dict):
        raise ConversionError(f"{path}: expected a dict, found {type(data).__name__}")
    return data


def convert(data, shape_count):
    need = ["v_template", "shapedirs", "posedirs", "J_regressor", "weights", "kintree_table"]
    missing = [k for k in need if k not in data]
    if missing:
        raise ConversionError("the model lacks " + ", ".join(f"`{k}`" for k in missing))
    v = as_array(data["v_template"], "v_template").astype(np.float64)
    if v.ndim != 2 or v.shape[1] != 3:
        raise ConversionError(f"`v_template` has shape {v.shape}, expected [N, 3]")
    n = v.shape[0]
    sd = as_array(data["shapedirs"], "shapedirs").astype(np.float64)
    if sd.ndim != 3 or sd.shape[:2] != (n, 3):
        raise ConversionError(f"`shapedirs` has shape {sd.shape}, expected [{n}, 3, K]")
    if sd.shape[2] <= shape_count:
        raise ConversionError(f"`shapedirs` has {sd.shape[2]} directions; with --shape-count {shape_count} none are left for expressions")
    pd = as_array(data["posedirs"], "posedirs").astype(np.float64)
    jr = as_array(data["J_regressor"], "J_regressor").astype(np.float64)
    w = as_array(data["weights"], "weights").astype(np.float64)
    kt = as_array(data["kintree_table"], "kintree_table")
    if jr.ndim != 2 or jr.shape[1] != n:
        raise ConversionError(f"`J_regressor` has shape {jr.shape}, expected [J, {n}]")
    j = jr.shape[0]
    if w.shape != (n, j):
        raise ConversionError(f"`weights` has shape {w.shape}, expected [{n}, {j}]")
    if pd.shape != (n, 3, 9 * (j - 1)):
        raise ConversionError(f"`posedirs` has shape {pd.shape}, expected [{n}, 3, {9 * (j - 1)}]")
    if kt.ndim != 2 or kt.shape[1] != j:
        raise ConversionError(f"`kintree_table` has shape {kt.shape}, expected [2, {j}]")
    parents = kt[0].astype(np.int64)
    # The root's parent is stored as -1 or as 2^32 - 1 (unsigned); both mean "none".
    parents[(parents < 0) | (parents >= j)] = -1
    tensors = {
        "v_template": v,
        "shapedirs": sd[:, :, :shape_count],
        "exprdirs": sd[:, :, shape_count:],
        "posedirs": pd,
        "J_regressor": jr,
        "weights": w,
    }
    out = {}
    for k, a in tensors.items():
        if not np.all(np.isfinite(a)):
            raise ConversionError(f"`{k}` has non-finite values")
        out[k] = np.ascontiguousarray(a, dtype="<f4")
    out["parents"] = np.ascontiguousarray(parents, dtype="<i8")
    return out


def write_safetensors(path, tensors, metadata):
    header = {"__metadata__": metadata}
    blobs = []
    offset = 0
    for name, a in tensors.items():
        b = a.tobytes()
        dtype = {np.dtype("<f4"): "F32", np.dtype("<i8"): "I64"}[a.dtype]
        header[name] = {"dtype": dtype, "shape": list(a.shape), "data_offsets": [offset, offset + len(b)]}
        blobs.append(b)
        offset += len(b)
    h = json.dumps(header, separators=(",", ":")).encode("utf-8")
    h += b" " * ((8 - len(h) % 8) % 8)
    with open(path, "wb") as f:
        f.write(struct.pack("<Q", len(h)))
        f.write(h)
        for b in blobs:
            f.write(b)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("pkl", help="FLAME model pickle (generic_model.pkl, flame2023.pkl)")
    ap.add_argument("out", help="output .safetensors")
    ap.add_argument("--shape-count", type=int, default=300, help="identity directions at the start of shapedirs (FLAME: 300; the rest are expressions)")
    a = ap.parse_args(argv)
    try:
        tensors = convert(load_flame(a.pkl), a.shape_count)
    except ConversionError as e:
        print(f"error: {a.pkl}: {e}", file=sys.stderr)
        return 1
    except (OSError, pickle.UnpicklingError, EOFError, KeyError, ValueError) as e:
        print(f"error: {a.pkl}: cannot read the model: {e}", file=sys.stderr)
        return 1
    write_safetensors(a.out, tensors, {"format": "facecast-flame", "version": "1", "source": a.pkl.split("/")[-1]})
    n = tensors["v_template"].shape[0]
    print(f"wrote {a.out}: {n} vertices, {tensors['shapedirs'].shape[2]} shape and {tensors['exprdirs'].shape[2]} expression directions, {tensors['J_regressor'].shape[0]} joints")
    return 0


if __name__ == "__main__":
    sys.exit(main())
