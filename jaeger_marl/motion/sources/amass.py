"""AMASS ``.npz`` files (SMPL-H "G" or SMPL-X "N" parameters) through ``smplx`` and user SMPL files.

The SMPL-family model files are licensed for non-commercial use and may not be redistributed
(vchoutas/smplx ``LICENSE``, SMPL/MANO/SMPL-X sites), so they are never shipped: download them
yourself and pass ``model_dir`` laid out as ``smplx.create`` expects, e.g.
``model_dir/smplh/SMPLH_MALE.npz`` or ``model_dir/smplx/SMPLX_NEUTRAL.npz``. The model is the one
of the file's ``gender`` field (AMASS fits its bodies with the gendered models; ``neutral`` for a
file without one) unless ``gender`` is given, e.g. ``"neutral"`` when only that model is at hand.
Field names follow
nghorbani/amass (``poses``, ``trans``, ``betas``, ``gender``, ``mocap_framerate``); SMPL-X
"stageii" files spell the rate ``mocap_frame_rate``. AMASS is z-up already.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ... import MissingExtra
from ...npz import open_npz
from ..human import HumanMotion
from ..skeleton import BODY_JOINTS

_POSE_WIDTH = {"smplh": 156, "smplx": 165}
CHUNK = 1024  # frames per body-model forward pass


def _field_name(data, path: Path, *names: str) -> str:
    """The first of ``names`` the file holds (files spell some fields two ways)."""
    for name in names:
        if name in data.files:
            return name
    raise ValueError(f"{path}: missing field {' or '.join(repr(n) for n in names)} (has {data.files})")


def model_file(model_dir: str | Path, model_type: str, gender: str) -> Path:
    """The SMPL-H/SMPL-X model file smplx will read, or a FileNotFoundError naming the candidates."""
    folder = Path(model_dir) / model_type
    candidates = [folder / f"{model_type.upper()}_{gender.upper()}.{ext}" for ext in ("npz", "pkl")]
    for c in candidates:
        if c.is_file():
            return c
    raise FileNotFoundError(
        f"SMPL model file not found: looked for {[str(c) for c in candidates]}. Download the "
        f"{model_type.upper()} model from its official site (licence forbids shipping it) and pass "
        f"its parent folder as model_dir, or choose a gender whose model you have (--smpl-gender, "
        f"gender=)")


def load_amass(path: str | Path, model_dir: str | Path, gender: str | None = None) -> HumanMotion:
    """Global positions of the 22 body joints from an AMASS parameter file, through the body
    model of ``gender`` (``neutral`` / ``male`` / ``female``; default: the file's own)."""
    path = Path(path)
    with open_npz(path, "file of AMASS parameters", ("poses", "trans", "betas")) as data:
        poses = data["poses"].astype(np.float64)
        trans = data["trans"].astype(np.float64)
        betas = data["betas"].astype(np.float64).reshape(-1)
        fps = data.frame_rate(_field_name(data, path, "mocap_framerate", "mocap_frame_rate"))
        file_gender = data.name("gender") if "gender" in data.files else "neutral"  # str or bytes
    model_type = next((k for k, w in _POSE_WIDTH.items() if poses.ndim == 2 and poses.shape[1] == w), None)
    if model_type is None:
        raise ValueError(f"{path}: field 'poses' has shape {poses.shape}, expected (T, 156) SMPL-H "
                         f"or (T, 165) SMPL-X")
    if trans.shape != (len(poses), 3):
        raise ValueError(f"{path}: field 'trans' has shape {trans.shape}, expected ({len(poses)}, 3)")
    for name, arr in (("poses", poses), ("trans", trans), ("betas", betas)):
        if not np.isfinite(arr).all():
            raise ValueError(f"{path}: field {name!r} contains NaN or inf")
    gender = (gender or file_gender).lower()
    model_path = model_file(model_dir, model_type, gender)
    try:
        import smplx
    except ImportError as exc:
        raise MissingExtra("reading AMASS parameters needs the smplx package: "
                           "pip install 'jaeger-marl[amass]'") from exc
    from .._torch import require_torch

    torch = require_torch()
    # A fixed batch (the last chunk padded): smplx's default hand/face parameters have the
    # model's batch size, and they do not move the 22 body joints.
    model = smplx.create(str(Path(model_dir)), model_type=model_type, gender=gender,
                         ext=model_path.suffix[1:], num_betas=len(betas), use_pca=False,
                         flat_hand_mean=True, batch_size=CHUNK)
    beta = torch.as_tensor(betas, dtype=torch.float32).expand(CHUNK, -1)
    joints = []
    with torch.no_grad():
        for start in range(0, len(poses), CHUNK):
            n = min(CHUNK, len(poses) - start)
            pad = ((0, CHUNK - n), (0, 0))
            p = torch.as_tensor(np.pad(poses[start:start + n], pad, mode="edge"), dtype=torch.float32)
            t = torch.as_tensor(np.pad(trans[start:start + n], pad, mode="edge"), dtype=torch.float32)
            out = model(global_orient=p[:, :3], body_pose=p[:, 3:66], transl=t, betas=beta,
                        return_verts=False)
            joints.append(out.joints[:n, :len(BODY_JOINTS)].double().numpy())
    return HumanMotion(path.stem, fps, np.concatenate(joints), BODY_JOINTS, str(path))
