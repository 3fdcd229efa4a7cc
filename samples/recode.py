"""Re-encode a rendered case through another codec or a photometric change, so that benches measure
the tool on footage unlike the generator's own (its sigma-2 Gaussian noise and x264).

    python samples/recode.py CASE_DIR VARIANT [--out DIR] [--seed N]

Variants (what a user's footage differs by):
  mjpeg   Motion-JPEG, qscale 10, in QuickTime (high-speed camera exports, 8x8 block artefacts)
  hevc    H.265 (libx265) crf 30 (phone and NVR footage, heavy in-loop filtering)
  vp9     VP9 (libvpx) crf 45 (web exports)
  gamma   darker and contrast-compressed (gamma 1.6, gain 0.6) with sigma 4 grey-level noise, x264 crf 23
          (dusk, a cheaper sensor)
  soft    Gaussian defocus sigma 0.8 px and sigma 3 noise, x264 crf 23 (a soft lens)
The frames keep their presentation timestamps (so dropped or repeated frames and odd rates survive).
The case folder's case.json gets the new video name; truth.json is left as it is (geometry is
unchanged). Colour is encoded as 4:2:0 like the sources users bring.
"""
from __future__ import annotations

import argparse
import json
from fractions import Fraction
from pathlib import Path

import av
import cv2
import numpy as np

VARIANTS = {
    "mjpeg": {"codec": "mjpeg", "ext": "mov", "pix": "yuvj420p", "qscale": 10, "options": {}},
    "hevc": {"codec": "libx265", "ext": "mp4", "pix": "yuv420p",
             "options": {"crf": "30", "x265-params": "log-level=error:pools=1:frame-threads=1"}},
    "vp9": {"codec": "libvpx-vp9", "ext": "webm", "pix": "yuv420p", "options": {"crf": "45", "b": "0", "threads": "1"}},
    "gamma": {"codec": "libx264", "ext": "mp4", "pix": "yuv420p", "options": {"crf": "23", "threads": "1"},
              "gamma": 1.6, "gain": 0.6, "noise": 4.0},
    "soft": {"codec": "libx264", "ext": "mp4", "pix": "yuv420p", "options": {"crf": "23", "threads": "1"},
             "blur_sigma_px": 0.8, "noise": 3.0},
}


def _photometric(img: np.ndarray, v: dict, rng: np.random.Generator) -> np.ndarray:
    """RGB uint8 -> RGB uint8 after the variant's blur, gamma/gain and noise (grey levels)."""
    x = img.astype(np.float32)
    if v.get("blur_sigma_px"):
        x = cv2.GaussianBlur(x, (0, 0), v["blur_sigma_px"])
    if v.get("gamma"):
        x = 255.0 * v.get("gain", 1.0) * (x / 255.0) ** v["gamma"]
    if v.get("noise"):
        x = x + rng.normal(0.0, v["noise"], x.shape).astype(np.float32)
    return np.clip(np.rint(x), 0, 255).astype(np.uint8)


def recode_video(src: Path, dst: Path, variant: str, seed: int = 0) -> Path:
    """Decode `src`, apply `variant` (VARIANTS), encode to `dst` keeping each frame's timestamp."""
    if variant not in VARIANTS:
        raise ValueError(f"recode: unknown variant {variant!r}; choose from {', '.join(VARIANTS)}")
    v = VARIANTS[variant]
    rng = np.random.default_rng(seed)
    with av.open(str(src)) as inp:
        ist = inp.streams.video[0]
        rate = ist.average_rate or ist.guessed_rate or Fraction(25)
        with av.open(str(dst), "w") as out:
            st = out.add_stream(v["codec"], rate=rate)
            st.width, st.height, st.pix_fmt = ist.width, ist.height, v["pix"]
            st.time_base = ist.time_base
            st.codec_context.time_base = ist.time_base  # frames carry the source's pts unchanged
            st.options = dict(v["options"])
            if "qscale" in v:
                st.codec_context.qscale = v["qscale"]
                st.codec_context.flags |= av.codec.context.Flags.qscale
            for fr in inp.decode(ist):
                img = fr.to_ndarray(format="rgb24")
                if any(k in v for k in ("gamma", "noise", "blur_sigma_px")):
                    img = _photometric(img, v, rng)
                nf = av.VideoFrame.from_ndarray(img, format="rgb24").reformat(format=v["pix"])
                nf.pts, nf.time_base = fr.pts, ist.time_base
                for p in st.encode(nf):
                    out.mux(p)
            for p in st.encode():
                out.mux(p)
    return dst


def recode_case(case_dir: Path, variant: str, out_dir: Path | None = None, seed: int = 0) -> Path:
    """Recode the case in `case_dir` (case.json + its video) into `out_dir` (default: in place);
    returns the new case.json."""
    case_dir = Path(case_dir)
    out_dir = Path(out_dir or case_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    case = json.loads((case_dir / "case.json").read_text())
    src = case_dir / case["video"]
    name = f"video_{variant}.{VARIANTS[variant]['ext']}"
    recode_video(src, out_dir / name, variant, seed)
    case["video"] = name
    for extra in ("truth.json",):
        if (case_dir / extra).exists() and out_dir != case_dir:
            (out_dir / extra).write_bytes((case_dir / extra).read_bytes())
    (out_dir / "case.json").write_text(json.dumps(case, indent=1))
    return out_dir / "case.json"


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("case_dir")
    p.add_argument("variant", choices=sorted(VARIANTS))
    p.add_argument("--out")
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    print(recode_case(Path(a.case_dir), a.variant, Path(a.out) if a.out else None, a.seed))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
