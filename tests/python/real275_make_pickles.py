"""Writes the label-like pickles the Rust pickle tests decode (tests/data/real275/).

Every combination of pickle protocol 2, 3, 4 and numpy module naming (numpy 1.x
`numpy.core.multiarray`, numpy 2.x `numpy._core.multiarray`) of the same label dict,
plus `expected.json` holding the values the decoder must return, plus one pickle
with a global outside the supported subset. Run with python3 + numpy (1.x or 2.x):
the module names are chosen explicitly, whichever numpy is installed.

    python3 tests/python/real275_make_pickles.py tests/data/real275
"""
import io
import json
import os
import pickle
import sys
import types

import numpy as np


def label_dict():
    rng = np.random.default_rng(275)
    n = 3
    rot = np.stack([np.linalg.qr(rng.normal(size=(3, 3)))[0] for _ in range(n)]).astype(np.float32)
    trans = rng.uniform(-0.3, 1.0, size=(n, 3)).astype(np.float32)
    scales = rng.uniform(0.1, 0.5, size=n).astype(np.float32)
    size = rng.uniform(0.2, 1.0, size=(n, 3))
    poses = np.zeros((n, 4, 4), dtype=np.float32)
    poses[:, :3, :3] = rot * scales[:, None, None]
    poses[:, :3, 3] = trans
    poses[:, 3, 3] = 1
    return {
        "class_ids": np.array([6, 2, 1], dtype=np.int64),
        "bboxes": np.array([[10, 20, 110, 220], [5, 6, 7, 8], [0, 0, 479, 639]], dtype=np.int32),
        "instance_ids": [1, 3, 7],
        "model_list": [np.str_("mug_brown_starbucks_norm"), np.str_("bowl_blue_white_chinese_norm"),
                       np.str_("bottle_red_stanford_norm")],
        "size": size,
        "scales": scales,
        "rotations": rot,
        "translations": trans,
        "poses": poses,
        "handle_visibility": np.array([0, 1, 1], dtype=np.int64),
        # Beyond what the converter needs, to cover the rest of the subset.
        "extras": {
            "fortran": np.asfortranarray(np.arange(6, dtype=np.float64).reshape(2, 3)),
            "big_endian": np.array([1, -2, 300], dtype=">i4"),
            "uint8": np.array([0, 255], dtype=np.uint8),
            "bools": np.array([True, False, True]),
            "unicode_array": np.array(["ab", "cde"]),
            "float64_scalar": np.float64(-2.5),
            "int32_scalar": np.int32(-7),
            "bool_scalar": np.bool_(True),
            "empty_str": np.str_(""),
            "tuple": (1, 2.5, None, True, False, "x"),
            "bytes": b"\x00\xffraw",
            "big_int": 2 ** 40,
            "negative_int": -123456,
            "empty": np.zeros((0, 3), dtype=np.float32),
            "shared": None,
        },
    }


def to_json(v):
    """The decoded form the Rust reader is expected to produce."""
    if isinstance(v, np.ndarray):
        kind = {"f": "float", "i": "int", "u": "int", "b": "bool", "U": "str"}[v.dtype.kind]
        flat = np.ascontiguousarray(v).reshape(-1).tolist()
        return {"ndarray": kind, "shape": list(v.shape), "data": flat}
    if isinstance(v, np.generic):
        return to_json(v.item())
    if isinstance(v, dict):
        return {"dict": [[to_json(k), to_json(x)] for k, x in v.items()]}
    if isinstance(v, list):
        return {"list": [to_json(x) for x in v]}
    if isinstance(v, tuple):
        return {"tuple": [to_json(x) for x in v]}
    if isinstance(v, bytes):
        return {"bytes": list(v)}
    if isinstance(v, bool) or v is None or isinstance(v, (int, float, str)):
        return v
    raise TypeError(type(v))


class RenamingPickler(pickle.Pickler):
    """Writes numpy's reconstructors under a chosen module name.

    numpy 2 names them numpy._core.multiarray; numpy 1 named them
    numpy.core.multiarray. A stand-in module holding same-named functions lets the
    standard pickler emit either spelling.
    """

    def __init__(self, f, protocol, module):
        super().__init__(f, protocol=protocol)
        self.module = module
        fake = types.ModuleType(module)
        for name in ("_reconstruct", "scalar"):
            def stand_in(*a):
                raise RuntimeError("never called")
            stand_in.__module__ = module
            stand_in.__qualname__ = stand_in.__name__ = name
            setattr(fake, name, stand_in)
        self.fake = fake

    def reducer_override(self, obj):
        if isinstance(obj, (np.ndarray, np.generic)):
            rv = obj.__reduce__()
            fn = rv[0]
            if getattr(fn, "__name__", None) in ("_reconstruct", "scalar"):
                return (getattr(self.fake, fn.__name__),) + tuple(rv[1:])
            return rv
        return NotImplemented


def dump(obj, protocol, module):
    saved = sys.modules.get(module)
    parent, _, _ = module.rpartition(".")
    buf = io.BytesIO()
    p = RenamingPickler(buf, protocol, module)
    sys.modules[module] = p.fake
    try:
        p.dump(obj)
    finally:
        if saved is None:
            del sys.modules[module]
        else:
            sys.modules[module] = saved
    return buf.getvalue()


def main(out):
    os.makedirs(out, exist_ok=True)
    d = label_dict()
    # The same object twice, so the memo (BINGET of a shared array) is exercised.
    d["extras"]["shared"] = [d["scales"], d["scales"]]
    names = []
    for protocol in (2, 3, 4):
        for tag, module in (("np1", "numpy.core.multiarray"), ("np2", "numpy._core.multiarray")):
            data = dump(d, protocol, module)
            assert module.encode() in data or module.rsplit(".", 1)[0].encode() in data
            name = f"label_p{protocol}_{tag}.pkl"
            with open(os.path.join(out, name), "wb") as f:
                f.write(data)
            # The file must load back with the real numpy, whatever its version.
            back = pickle.loads(data.replace(b"numpy.core.multiarray", b"numpy._core.multiarray")
                                if protocol < 4 and np.__version__ >= "2" else data)
            assert back["model_list"][0] == "mug_brown_starbucks_norm"
            names.append(name)
    with open(os.path.join(out, "expected.json"), "w") as f:
        json.dump({"files": names, "value": to_json(d)}, f, indent=1)
    # A label-like pickle whose dict holds a global outside the subset.
    with open(os.path.join(out, "label_unknown_global.pkl"), "wb") as f:
        f.write(pickle.dumps({"class_ids": np.array([1]), "when": __import__("datetime").date(2024, 6, 1)},
                             protocol=4))


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "tests/data/real275")
