"""Run an exported policy with onnxruntime and numpy only (no torch): for the autopilot and evaluation.

``swarm export`` writes ``policy.onnx`` and ``policy.onnx.json`` (the sidecar: SpaceSpec fields,
environment, algorithm, scenario and run). :func:`load_policy` reads both, checks the file's
hash and the network's shapes against the sidecar and, given the spec of the environment it will
fly in, refuses a policy trained for another spec::

    policy = load_policy("policy.onnx", env_spec)   # PolicySpecError on a mismatch
    actions = policy(obs)                           # obs (M, obs_dim) -> (M, act_dim)
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from deploy.spec import spec_as_dict, spec_mismatches

POLICY_FORMAT = "swarm-policy/1"


class PolicyFileError(ValueError):
    """The policy or its sidecar is missing, corrupt or inconsistent."""


class PolicySpecError(ValueError):
    """The policy was trained for a different observation/action spec than the environment's."""


def sidecar_path(onnx_path: str | Path) -> Path:
    p = Path(onnx_path)
    return p.with_name(p.name + ".json")


class OnnxPolicy:
    """A loaded policy: ``policy(obs)`` maps obs (M, obs_dim) or (obs_dim,) float32 to deterministic
    actions (M, act_dim) -- float32 in [-1, 1] (continuous) or int64 choices (discrete)."""

    def __init__(self, path: str | Path) -> None:
        import onnxruntime as ort

        self.path = Path(path)
        meta_path = sidecar_path(self.path)
        if not self.path.is_file():
            raise PolicyFileError(f"policy file not found: {self.path}")
        if not meta_path.is_file():
            raise PolicyFileError(f"{self.path}: its sidecar {meta_path.name} is missing")
        try:
            self.meta: dict[str, Any] = json.loads(meta_path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise PolicyFileError(f"{meta_path}: not valid JSON ({exc})") from None
        if not isinstance(self.meta, dict) or self.meta.get("format") != POLICY_FORMAT or "spec" not in self.meta:
            raise PolicyFileError(f"{meta_path}: not a swarm policy sidecar (format {POLICY_FORMAT!r} expected)")
        blob = self.path.read_bytes()
        digest = hashlib.sha256(blob).hexdigest()
        if self.meta.get("onnx_sha256") not in (None, digest):
            raise PolicyFileError(f"{self.path}: contents do not match the sidecar's sha256 (corrupt or replaced file)")
        try:
            opts = ort.SessionOptions()
            opts.intra_op_num_threads = 1
            self.session = ort.InferenceSession(blob, sess_options=opts, providers=["CPUExecutionProvider"])
        except Exception as exc:  # noqa: BLE001 - onnxruntime raises its own exception types
            raise PolicyFileError(f"{self.path}: not a loadable ONNX model ({str(exc)[:160]})") from None
        self.spec: dict[str, Any] = spec_as_dict(self.meta["spec"])
        inp = self.session.get_inputs()[0]
        if inp.shape[-1] != self.spec["obs_dim"]:
            raise PolicyFileError(
                f"{self.path}: network input {inp.shape} does not match obs_dim {self.spec['obs_dim']}"
            )
        self.input_name = inp.name
        self.output_name = self.session.get_outputs()[0].name

    @property
    def obs_dim(self) -> int:
        return int(self.spec["obs_dim"])

    def check(self, env_spec: Any) -> None:
        """Raise PolicySpecError unless the policy fits ``env_spec`` (a SpaceSpec or a dict of its fields)."""
        diffs = spec_mismatches(self.spec, env_spec)
        if diffs:
            raise PolicySpecError(
                f"{self.path}: policy does not fit this environment ({'; '.join(diffs)}); "
                f"it was trained by {self.meta.get('algo')} on {self.meta.get('env')}"
            )

    def __call__(self, obs: NDArray[Any]) -> NDArray[Any]:
        x = np.asarray(obs, dtype=np.float32)
        single = x.ndim == 1
        x = x.reshape(-1, self.obs_dim)
        out = self.session.run([self.output_name], {self.input_name: x})[0]
        return np.asarray(out[0] if single else out)


def load_policy(path: str | Path, env_spec: Any | None = None) -> OnnxPolicy:
    """Load ``path`` (+ sidecar); with ``env_spec``, refuse it unless it fits (PolicySpecError)."""
    policy = OnnxPolicy(path)
    if env_spec is not None:
        policy.check(env_spec)
    return policy
