#!/usr/bin/env python3
"""Writes the named seed inputs of the fuzz targets into fuzz/corpus/<target>/.

Python 3 standard library only (no torch, no numpy): the PyTorch checkpoints are written the
way `torch.save` writes them (a stored zip holding `data.pkl`, pickle protocol 2 with
`torch._utils._rebuild_tensor_v2` and persistent storage ids, and one file per storage), the
safetensors files by their format (8-byte header length, JSON header, data). The model,
bundle, Wav2Vec2 and map files are the repository's own where it has them. Every seed is
deterministic, so running this twice writes the same bytes; the rest of each committed corpus
is what `cargo fuzz cmin` kept from the long runs (file names are content hashes).

    python3 scripts/fuzz_seeds.py            # all targets
    python3 scripts/fuzz_seeds.py pickle map # some
    python3 scripts/fuzz_seeds.py fixtures   # model/tests/data/fuzz/ (the regression inputs)

`decode` runs facecast-protocol's `write_datagrams` example (cargo, in the main workspace).

Audio seeds in FLAC, MP3 and Ogg Vorbis are made with ffmpeg when it is installed (they are
committed, so CI does not need it).
"""

import io
import json
import math
import os
import pickle
import shutil
import struct
import subprocess
import sys
import types
import zipfile
from collections import OrderedDict

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CORPUS = os.path.join(ROOT, "fuzz", "corpus")


def out(target, name, data):
    d = os.path.join(CORPUS, target)
    os.makedirs(d, exist_ok=True)
    if isinstance(data, str):
        data = data.encode()
    with open(os.path.join(d, name), "wb") as f:
        f.write(data)


def copy(target, name, rel):
    with open(os.path.join(ROOT, rel), "rb") as f:
        out(target, name, f.read())


# ---------------------------------------------------------------------------------------------
# audio: WAV of every sample format and some odd headers


def tone(frames, channels, phase=0.0):
    """Frames × channels samples of a quiet 440 Hz-ish tone, in [-0.5, 0.5]."""
    return [
        0.5 * math.sin(phase + 0.07 * i + 0.9 * c) for i in range(frames) for c in range(channels)
    ]


def pcm(samples, bits):
    if bits == 8:
        return bytes(int(round(s * 127)) + 128 for s in samples)
    scale = (1 << (bits - 1)) - 1
    b = bytearray()
    for s in samples:
        v = int(round(s * scale))
        b += v.to_bytes(bits // 8, "little", signed=True)
    return bytes(b)


def fmt_chunk(tag, channels, rate, bits, extensible=False):
    align = channels * bits // 8
    body = struct.pack("<HHIIHH", 0xFFFE if extensible else tag, channels, rate, rate * align, align, bits)
    if extensible:
        guid_tail = b"\x00\x00\x00\x00\x10\x00\x80\x00\x00\xaa\x00\x38\x9b\x71"
        mask = (1 << channels) - 1
        body += struct.pack("<HHI", 22, bits, mask) + struct.pack("<H", tag) + guid_tail
    return b"fmt " + struct.pack("<I", len(body)) + body


def chunk(tag, body):
    pad = b"\x00" if len(body) % 2 else b""
    return tag + struct.pack("<I", len(body)) + body + pad


def riff(chunks, size=None):
    body = b"WAVE" + b"".join(chunks)
    return b"RIFF" + struct.pack("<I", len(body) if size is None else size) + body


def wav(tag, channels, rate, bits, data, extensible=False, extra=()):
    return riff([fmt_chunk(tag, channels, rate, bits, extensible), *extra, chunk(b"data", data)])


def audio_seeds():
    t = "audio"
    mono = tone(64, 1)
    stereo = tone(48, 2)
    out(t, "pcm8_mono_16k.wav", wav(1, 1, 16000, 8, pcm(mono, 8)))
    out(t, "pcm16_mono_16k.wav", wav(1, 1, 16000, 16, pcm(mono, 16)))
    out(t, "pcm16_stereo_44k1.wav", wav(1, 2, 44100, 16, pcm(stereo, 16)))
    out(t, "pcm24_mono_48k.wav", wav(1, 1, 48000, 24, pcm(mono, 24)))
    out(t, "pcm32_mono_8k.wav", wav(1, 1, 8000, 32, pcm(mono, 32)))
    out(t, "float32_mono_16k.wav", wav(3, 1, 16000, 32, struct.pack("<64f", *mono)))
    out(t, "float32_stereo_22k05.wav", wav(3, 2, 22050, 32, struct.pack("<96f", *stereo)))
    out(t, "float64_mono_16k.wav", wav(3, 1, 16000, 64, struct.pack("<64d", *mono)))
    out(t, "extensible_pcm16_stereo.wav", wav(1, 2, 48000, 16, pcm(stereo, 16), extensible=True))
    out(t, "extensible_float32_mono.wav", wav(3, 1, 16000, 32, struct.pack("<64f", *mono), extensible=True))
    out(t, "pcm16_6ch_16k.wav", wav(1, 6, 16000, 16, pcm(tone(8, 6), 16)))
    out(t, "pcm16_rate_4000.wav", wav(1, 1, 4000, 16, pcm(mono, 16)))
    out(t, "pcm16_rate_768000.wav", wav(1, 1, 768000, 16, pcm(mono, 16)))
    out(t, "pcm16_list_chunk.wav", wav(1, 1, 16000, 16, pcm(mono, 16),
                                      extra=[chunk(b"LIST", b"INFOISFT\x05\x00\x00\x00sox\x00\x00")]))
    out(t, "pcm8_odd_data.wav", wav(1, 1, 16000, 8, pcm(tone(33, 1), 8)))
    out(t, "float32_fact_chunk.wav", wav(3, 1, 16000, 32, struct.pack("<16f", *mono[:16]),
                                         extra=[chunk(b"fact", struct.pack("<I", 16))]))
    # What ffmpeg and sox write to a pipe: RIFF and data sizes unknown (0xFFFFFFFF).
    body = fmt_chunk(1, 1, 16000, 16) + b"data" + struct.pack("<I", 0xFFFFFFFF) + pcm(mono, 16)
    out(t, "pipe_sizes_ffff.wav", b"RIFF" + struct.pack("<I", 0xFFFFFFFF) + b"WAVE" + body)
    # Damaged: the data chunk declares more than the file holds; the header declares 1 Hz.
    data = pcm(mono, 16)
    out(t, "truncated_data.wav", riff([fmt_chunk(1, 1, 16000, 16), b"data" + struct.pack("<I", 4 * len(data)) + data]))
    out(t, "rate_1hz.wav", wav(1, 1, 1, 16, pcm(mono, 16)))
    out(t, "zero_frames.wav", wav(1, 1, 16000, 16, b""))
    # Other containers, where ffmpeg is installed (made from a WAV seed).
    ffmpeg = shutil.which("ffmpeg")
    if ffmpeg:
        src = os.path.join(CORPUS, t, "pcm16_mono_16k.wav")
        longer = os.path.join(CORPUS, t, ".tone.wav")
        with open(longer, "wb") as f:
            f.write(wav(1, 1, 16000, 16, pcm(tone(480, 1), 16)))
        for name, args in [
            ("tone.flac", ["-c:a", "flac"]),
            ("tone_stereo.flac", ["-ac", "2", "-c:a", "flac", "-sample_fmt", "s32"]),
            ("tone.mp3", ["-c:a", "libmp3lame", "-b:a", "32k"]),
            ("tone.ogg", ["-c:a", "libvorbis", "-q:a", "0"]),
        ]:
            dst = os.path.join(CORPUS, t, name)
            subprocess.run([ffmpeg, "-v", "error", "-y", "-bitexact", "-i", longer, *args,
                            "-map_metadata", "-1", "-fflags", "+bitexact", dst], check=True)
            if name.endswith(".flac"):
                strip_flac_padding(dst)
        os.remove(longer)
        del src


def strip_flac_padding(path):
    """Drops the PADDING metadata blocks ffmpeg writes (8 kB of zeros a fuzzer would mutate)."""
    with open(path, "rb") as f:
        data = f.read()
    assert data[:4] == b"fLaC"
    pos, blocks = 4, []
    while True:
        head = data[pos]
        length = int.from_bytes(data[pos + 1:pos + 4], "big")
        blocks.append((head & 0x7F, data[pos + 4:pos + 4 + length]))
        pos += 4 + length
        if head & 0x80:
            break
    kept = [(t, b) for t, b in blocks if t != 1]
    meta = b""
    for i, (t, b) in enumerate(kept):
        last = 0x80 if i == len(kept) - 1 else 0
        meta += bytes([last | t]) + len(b).to_bytes(3, "big") + b
    with open(path, "wb") as f:
        f.write(b"fLaC" + meta + data[pos:])


# ---------------------------------------------------------------------------------------------
# safetensors


def safetensors(tensors, metadata=None, pad=8):
    header = OrderedDict()
    if metadata is not None:
        header["__metadata__"] = metadata
    data = b""
    for name, (dtype, shape, raw) in tensors.items():
        header[name] = {"dtype": dtype, "shape": shape, "data_offsets": [len(data), len(data) + len(raw)]}
        data += raw
    h = json.dumps(header, separators=(",", ":")).encode()
    h += b" " * ((-len(h)) % pad)
    return struct.pack("<Q", len(h)) + h + data


def f32(*v):
    return struct.pack(f"<{len(v)}f", *v)


def safetensors_seeds():
    t = "safetensors"
    out(t, "f32_2x2.safetensors", safetensors({"w": ("F32", [2, 2], f32(1, 2, 3, 4))}))
    out(t, "face_like.safetensors", safetensors(OrderedDict([
        ("encoder.in_embed.0.weight", ("F32", [2, 3, 1], f32(*range(6)))),
        ("encoder.in_embed.0.bias", ("F32", [2], f32(0.5, -0.5))),
        ("encoder.in_infuse.1.running_mean", ("F32", [2], f32(0, 0))),
        ("encoder.in_infuse.1.num_batches_tracked", ("I64", [], struct.pack("<q", 7))),
    ]), metadata={"format": "pt"}))
    out(t, "f16_bf16_f64.safetensors", safetensors(OrderedDict([
        ("a", ("F16", [3], struct.pack("<3e", 1.0, -2.0, 0.5))),
        ("b", ("BF16", [2], bytes([0x80, 0x3F, 0x00, 0xC0]))),
        ("c", ("F64", [1, 2], struct.pack("<2d", 1.5, -1.5))),
    ])))
    out(t, "integers.safetensors", safetensors(OrderedDict([
        ("i32", ("I32", [2], struct.pack("<2i", 1, -1))),
        ("u8", ("U8", [4], bytes([0, 1, 2, 255]))),
        ("u32", ("U32", [1], struct.pack("<I", 9))),
        ("i16", ("I16", [2], struct.pack("<2h", 3, -3))),
        ("bool", ("BOOL", [2], bytes([0, 1]))),
    ])))
    out(t, "f8.safetensors", safetensors({"f8": ("F8_E4M3", [2], bytes([0x38, 0xB8]))}))
    out(t, "scalar_and_empty.safetensors", safetensors(OrderedDict([
        ("scalar", ("F32", [], f32(3.0))),
        ("empty", ("F32", [0, 4], b"")),
    ])))
    out(t, "empty_header.safetensors", safetensors({}, metadata={}))
    # Damaged: offsets past the data; a header length past the file.
    h = b'{"w":{"dtype":"F32","shape":[1000000,1000000],"data_offsets":[0,16]}}'
    out(t, "shape_over_data.safetensors", struct.pack("<Q", len(h)) + h + f32(1, 2, 3, 4))
    out(t, "header_len_huge.safetensors", struct.pack("<Q", 1 << 40) + b"{}")
    copy(t, "default_template.safetensors", "models/default/face/template.safetensors")


# ---------------------------------------------------------------------------------------------
# pickle: PyTorch checkpoints as torch.save writes them, with stand-ins for torch's classes


def fake_torch():
    """Modules `torch` and `torch._utils` with the names pickle must find."""
    torch = types.ModuleType("torch")
    utils = types.ModuleType("torch._utils")

    def _rebuild_tensor_v2(*a):  # never called: only pickled by reference
        raise NotImplementedError

    _rebuild_tensor_v2.__module__ = "torch._utils"
    _rebuild_tensor_v2.__qualname__ = "_rebuild_tensor_v2"
    utils._rebuild_tensor_v2 = _rebuild_tensor_v2
    torch._utils = utils
    for name in ["FloatStorage", "HalfStorage", "BFloat16Storage", "DoubleStorage", "LongStorage",
                 "IntStorage", "ByteStorage", "BoolStorage", "CharStorage", "ShortStorage"]:
        cls = type(name, (), {"__module__": "torch"})
        setattr(torch, name, cls)
    sys.modules["torch"] = torch
    sys.modules["torch._utils"] = utils
    return torch


class Storage:
    def __init__(self, kind, key, raw, numel):
        self.kind, self.key, self.raw, self.numel = kind, key, raw, numel


class Tensor:
    def __init__(self, storage, offset, size, stride):
        self.storage, self.offset, self.size, self.stride = storage, offset, size, stride

    def __reduce__(self):
        utils = sys.modules["torch._utils"]
        return (utils._rebuild_tensor_v2,
                (self.storage, self.offset, tuple(self.size), tuple(self.stride), False, OrderedDict()))


class TorchPickler(pickle.Pickler):
    def persistent_id(self, obj):
        if isinstance(obj, Storage):
            return ("storage", obj.kind, obj.key, "cpu", obj.numel)
        return None


def contiguous_stride(size):
    stride, s = [], 1
    for d in reversed(size):
        stride.insert(0, s)
        s *= d
    return stride


def pt(state, name="archive", compress=zipfile.ZIP_STORED):
    """A torch.save zip of `state` (a dict of Tensor, possibly nested)."""
    storages = []

    def collect(v):
        if isinstance(v, Tensor):
            if all(s is not v.storage for s in storages):
                storages.append(v.storage)
        elif isinstance(v, dict):
            for x in v.values():
                collect(x)

    collect(state)
    buf = io.BytesIO()
    TorchPickler(buf, protocol=2).dump(state)
    z = io.BytesIO()
    with zipfile.ZipFile(z, "w", compression=compress) as f:
        def put(path, data):
            info = zipfile.ZipInfo(f"{name}/{path}", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = compress
            f.writestr(info, data)

        put("data.pkl", buf.getvalue())
        put(".format_version", b"1")
        put(".storage_alignment", b"64")
        put("byteorder", b"little")
        for s in storages:
            put(f"data/{s.key}", s.raw)
        put("version", b"3\n")
        put(".data/serialization_id", b"0123456789012345678901234567890123456789")
    return z.getvalue()


def pickle_seeds():
    t = "pickle"
    torch = fake_torch()

    def tensor(kind, fmt, values, size, key, stride=None, offset=0):
        raw = struct.pack(f"<{len(values)}{fmt}", *values)
        st = Storage(kind, key, raw, len(values))
        return Tensor(st, offset, size, stride or contiguous_stride(size))

    w = tensor(torch.FloatStorage, "f", [1, 2, 3, 4], [2, 2], "0")
    out(t, "f32_2x2.pt", pt(OrderedDict([("w", w)])))
    out(t, "dtypes.pt", pt(OrderedDict([
        ("f16", tensor(torch.HalfStorage, "e", [1.0, -0.5], [2], "0")),
        ("bf16", Tensor(Storage(torch.BFloat16Storage, "1", bytes([0x80, 0x3F, 0, 0xC0]), 2), 0, [2], [1])),
        ("f64", tensor(torch.DoubleStorage, "d", [1.5, 2.5, 3.5], [3, 1], "2")),
        ("bn.num_batches_tracked", tensor(torch.LongStorage, "q", [12], [], "3")),
        ("i32", tensor(torch.IntStorage, "i", [1, -2], [2], "4")),
        ("u8", tensor(torch.ByteStorage, "B", [0, 255], [2], "5")),
        ("bool", tensor(torch.BoolStorage, "?", [True, False], [2], "6")),
    ])))
    # Views: a storage offset, two tensors sharing one storage, and a transposed (strided) one.
    shared = Storage(torch.FloatStorage, "0", struct.pack("<6f", *range(6)), 6)
    out(t, "views.pt", pt(OrderedDict([
        ("head", Tensor(shared, 0, [2], [1])),
        ("tail", Tensor(shared, 2, [2, 2], [2, 1])),
    ])))
    out(t, "strided.pt", pt(OrderedDict([("t", Tensor(shared, 0, [3, 2], [1, 3]))])))
    out(t, "head_like.pt", pt(OrderedDict([
        ("encoder.in_embed.0.weight", tensor(torch.FloatStorage, "f", [0.1] * 6, [2, 3, 1], "0")),
        ("encoder.in_embed.0.bias", tensor(torch.FloatStorage, "f", [0.0, 1.0], [2], "1")),
        ("decoder.out_embed.weight", tensor(torch.FloatStorage, "f", [0.2] * 6, [3, 2, 1], "2")),
    ]), name="head_layer"))
    out(t, "nested_state_dict.pt", pt({"state_dict": OrderedDict([("w", w)]), "epoch": 3}))
    out(t, "empty.pt", pt(OrderedDict()))
    out(t, "deflated.pt", pt(OrderedDict([("w", w)]), compress=zipfile.ZIP_DEFLATED))
    # Damaged: a shape past its storage, a storage past the file.
    big = Tensor(Storage(torch.FloatStorage, "0", f32(1, 2, 3, 4), 4), 0, [65535, 65535], [65535, 1])
    out(t, "shape_over_storage.pt", pt(OrderedDict([("w", big)])))
    long = Tensor(Storage(torch.FloatStorage, "0", f32(1, 2, 3, 4), 60000), 0, [2, 2], [2, 1])
    out(t, "storage_over_file.pt", pt(OrderedDict([("w", long)])))
    del sys.modules["torch"], sys.modules["torch._utils"]


# ---------------------------------------------------------------------------------------------
# manifest: model manifests, bundles, args.yml, Wav2Vec2 config.json

FACE_ARGS = """motion_model:
  target: model.cond_model_for_win30.diffnoise_2_motion_concat_w_audio_cond.unet_w_cond_mask
  params:
    in_channel: 30
    out_channel: 30
    ch: 16
    ch_multi: [1, 2]
    activation: swish
    norm: None
    padding_type: reflect
    num_identity_classes: 8
    dec_model: decoder_2layer_block_w_audio_new_layers
diffusion:
  target: diffusion.motiondiffuse_w_cust_noise_losses.GaussianDiffusion
  params:
    noise_schedule: cosine
    diffusion_steps: 500
    model_mean_type: ModelMeanType.START_X
    model_var_type: FIXED_SMALL
    rescale_timesteps: false
    noise_cfg:
      target: utils.noise.random_Noise
      params:
        std_scale: 1.0
"""

HEAD_ARGS = """motion_model:
  target: model.conv_head_model.unet_head
  params:
    in_channel: 3
    out_channel: 3
    ch: 32
    ch_multi: "(1, 2, 2)"
    activation: null
    norm: batch
    padding_type: zeros
    use_identity: true
    num_identity_classes: 4
    final_activation: swish
diffusion:
  target: diffusion.gaussian_diffusion_noclamp.GaussianDiffusion
  params:
    noise_schedule: linear
    diffusion_steps: "1000"
    model_var_type: FIXED_LARGE
    noise_cfg:
      target: utils.noise.Disp_Noise
      params:
        dataset_path: data/HDTF
        std_scale: 0.5
"""


def manifest_seeds():
    t = "manifest"
    copy(t, "default_face_manifest.json", "models/default/face/manifest.json")
    copy(t, "default_head_manifest.json", "models/default/head/manifest.json")
    copy(t, "default_holistic.json", "models/default/holistic.json")
    copy(t, "default_wav2vec2_config.json", "models/default/wav2vec2/config.json")
    copy(t, "w2v_tiny_config.json", "model/tests/data/face/w2v_tiny_config.json")
    copy(t, "w2v_tiny_layer_stable_config.json", "model/tests/data/wav2vec2/tiny_layer_stable/config.json")
    out(t, "face_args.yml", FACE_ARGS)
    out(t, "head_args.yml", HEAD_ARGS)
    out(t, "bundle_minimal.json", json.dumps({
        "format": "facecast-holistic", "version": 1, "face": "face/manifest.json",
        "audio_encoder": "wav2vec2/config.json",
        "face_layout": {"groups": [{"kind": "expression", "count": 50}, {"kind": "jaw"}]},
        "stream_window": 120, "offline_steps": "ddim25",
    }, indent=1))
    out(t, "head_manifest_uniform.json", json.dumps({
        "format": "facecast-model", "version": 1, "kind": "head", "weights": "model.safetensors",
        "head": {"in_channel": 3, "out_channel": 3, "ch": 32, "ch_multi": [1, 2, 2],
                 "activation": None, "norm": "batch", "padding_type": "zeros", "use_identity": True,
                 "num_identity_classes": 4, "final_activation": "swish"},
        "diffusion": {"noise_schedule": "linear", "diffusion_steps": 1000,
                      "model_var_type": "FIXED_LARGE", "clip_denoised": False},
        "noise": {"kind": "uniform", "std_scale": 0.5},
    }, indent=1))


# ---------------------------------------------------------------------------------------------
# map: retarget maps, JSON and CSV


def map_seeds():
    t = "map"
    out(t, "flame_to_arkit.json", json.dumps({
        "format": "facecast-map", "version": 1,
        "rows": ["arkit.jawOpen", "arkit.mouthFunnel", "arkit.eyeBlinkLeft"],
        "columns": ["jaw.x", "expression.0", "expression.49"],
        "matrix": [[2.5, 0.0, 0.0], [0.0, 0.8, 0.1], [0.0, 0.0, -1.0]],
        "offset": [0.0, 0.0, 0.05],
        "pass": ["neck", "eyes"],
        "metadata": {"fit_rmse": 0.01, "source": "seed"},
    }, indent=1))
    out(t, "arkit_to_flame.json", json.dumps({
        "format": "facecast-map", "version": 1,
        "rows": ["jaw.x", "expression.0", "expression.9", "eyes.left_x", "global.z"],
        "columns": ["arkit.jawOpen", "arkit.mouthClose", "arkit.eyeLookUpLeft"],
        "matrix": [[0.35, 0, 0], [1, -1, 0], [0, 0.5, 0], [0, 0, 0.3], [0, 0, 0]],
        "pass": ["neck"],
    }))
    out(t, "vertices.json", json.dumps({
        "format": "facecast-map", "version": 1,
        "rows": ["vertices.0.x", "vertices.3.z"], "columns": ["vertices.1.y", "neck.x"],
        "matrix": [[1, 0], [0, 1]], "offset": [],
    }))
    out(t, "pass_only.json", '{"format":"facecast-map","version":1,"rows":[],"columns":[],"matrix":[],"pass":["neck","jaw"]}')
    out(t, "flame_to_arkit.csv", "# FLAME jaw to ARKit\ntarget,offset,jaw.x,expression.0\n"
        "arkit.jawOpen,0,2.5,0\narkit.mouthSmileLeft,0.1,0,-0.75e-1\n")
    out(t, "arkit_to_vrm0.csv", "target,offset,arkit.jawOpen,arkit.mouthPucker,arkit.mouthStretchLeft\n"
        "arkit.jawOpen, 0 , 1, 0, 0\narkit.mouthPucker,0,0,1,0\narkit.mouthSmileLeft,0,0,0,0.5\n")


# ---------------------------------------------------------------------------------------------
# decode (facecast-protocol): real datagrams of every profile, from the protocol's example;
# recording: small JSON and CSV recordings


def decode_seeds():
    env = dict(os.environ)
    subprocess.run(["cargo", "run", "--quiet", "--release", "--locked", "-p", "facecast-protocol",
                    "--example", "write_datagrams", "--", os.path.join(CORPUS, "decode")],
                   cwd=ROOT, env=env, check=True)


def recording_seeds():
    t = "recording"
    frames = [{"index": i, "time": i / 30, "values": [0.1 * i, -0.25, 0.5, 0.0, 0.01 * i, 0.0]}
              for i in range(3)]
    head = {"format": "facecast-recording", "version": 1,
            "layout": {"groups": [{"kind": "jaw"}, {"kind": "neck"}]}, "fps": 30.0}
    lines = [json.dumps(f, separators=(",", ":")) for f in frames]
    text = json.dumps(head, separators=(",", ":"))[:-1] + ',"frames":[\n' + ",\n".join(lines) + "\n]}\n"
    out(t, "jaw_neck.json", text)
    streamed = dict(head, sample_rate=16000, seed=7, model={"name": "default", "version": "1", "sha256": "00"})
    out(t, "streamed_metadata_last.json", json.dumps(streamed, separators=(",", ":"))[:-1]
        + ',"frames":[\n' + ",\n".join(lines) + '\n],"metadata":{"chunk_starts":[0,2]}}\n')
    cols = ["frame", "time", "jaw.x", "jaw.y", "jaw.z", "neck.x", "neck.y", "neck.z"]
    rows = [",".join([str(f["index"]), repr(f["time"])] + [repr(v) for v in f["values"]]) for f in frames]
    out(t, "jaw_neck.csv", ",".join(cols) + "\n" + "\n".join(rows) + "\n")
    out(t, "header_line.csv", "# facecast-recording " + json.dumps(dict(head, fps=25.0), separators=(",", ":"))
        + "\n" + ",".join(cols) + "\n" + "\n".join(rows) + "\n")
    arkit = ["frame", "time", "arkit.jawOpen", "arkit.eyeBlinkLeft", "expression.0", "expression.1"]
    out(t, "columns_only.csv", ",".join(arkit) + "\n0,0.0,0.5,1.0,0.25,-0.25\n1,0.0333,0.4,0.0,0.0,0.0\n")


# ---------------------------------------------------------------------------------------------
# fixtures: the regression inputs of model/tests/checkpoint_fuzz.rs (model/tests/data/fuzz/),
# PyTorch checkpoints whose pickle candle's reader cannot take safely (fuzzer_oom_string.pt there
# is the fuzzer's own input, kept as it was found)


def raw_pt(pickle_bytes, storages=()):
    """A torch.save zip around a hand-written pickle stream."""
    z = io.BytesIO()
    with zipfile.ZipFile(z, "w", compression=zipfile.ZIP_STORED) as f:
        def put(path, data):
            f.writestr(zipfile.ZipInfo(f"archive/{path}", date_time=(1980, 1, 1, 0, 0, 0)), data)

        put("data.pkl", pickle_bytes)
        put("byteorder", b"little")
        for key, raw in storages:
            put(f"data/{key}", raw)
        put("version", b"3\n")
    return z.getvalue()


def unicode(s):
    return b"X" + struct.pack("<I", len(s)) + s.encode()


def fixture_seeds():
    d = os.path.join(ROOT, "model", "tests", "data", "fuzz")
    os.makedirs(d, exist_ok=True)

    def put(name, data):
        with open(os.path.join(d, name), "wb") as f:
            f.write(data)

    # {"w": "…"} whose string declares 4 294 967 280 bytes: candle allocates them before reading.
    put("string_length_4gb.pt", raw_pt(b"\x80\x02}X" + struct.pack("<I", 0xFFFFFFF0) + b"w" + b"s."))
    # {"w": []} behind 64 × (BINPUT 0, BINGET 0, TUPLE2): 2^64 objects once candle copies them.
    bomb = b"\x80\x02}" + unicode("w") + b"]" + b"q\x00h\x00\x86" * 64 + b"s."
    put("memo_bomb.pt", raw_pt(bomb))
    # {"w": ((((…None…)))}: 20 000 nested one-tuples (candle clones and drops objects recursively).
    put("deep_nesting.pt", raw_pt(b"\x80\x02}" + unicode("w") + b"N" + b"\x85" * 20_000 + b"s."))
    # A LONG1 of 9 bytes (candle shifts a u64 by 64).
    put("long_of_9_bytes.pt", raw_pt(b"\x80\x02}" + unicode("w") + b"\x8a\x09" + b"\x01" * 9 + b"s."))
    # _rebuild_tensor_v2 with two arguments instead of six: candle's Vec::remove(3) panics.
    short = (b"\x80\x02}" + unicode("w") + b"ctorch._utils\n_rebuild_tensor_v2\n"
             + b"(K\x00K\x01tR" + b"s.")
    put("rebuild_with_two_args.pt", raw_pt(short))
    # A view at storage offset 2 (floats) of a 6-float storage: valid, and once refused because
    # the offset, already in bytes, was multiplied by the element size again.
    view = (b"\x80\x02}" + unicode("tail") + b"ctorch._utils\n_rebuild_tensor_v2\n("
            + b"(" + unicode("storage") + b"ctorch\nFloatStorage\n" + unicode("0") + unicode("cpu")
            + b"K\x06tQ" + b"K\x02" + b"K\x02K\x02\x86" + b"K\x02K\x01\x86" + b"\x89"
            + b"ccollections\nOrderedDict\n)R" + b"tR" + b"s.")
    put("storage_offset_view.pt", raw_pt(view, [("0", struct.pack("<6f", *range(6)))]))


SEEDS = {
    "fixtures": fixture_seeds,
    "decode": decode_seeds,
    "recording": recording_seeds,
    "audio": audio_seeds,
    "safetensors": safetensors_seeds,
    "pickle": pickle_seeds,
    "manifest": manifest_seeds,
    "map": map_seeds,
}

if __name__ == "__main__":
    names = sys.argv[1:] or list(SEEDS)
    for n in names:
        SEEDS[n]()
        if n == "fixtures":
            print("model/tests/data/fuzz: written")
        else:
            print(f"fuzz/corpus/{n}: {len(os.listdir(os.path.join(CORPUS, n)))} files")
