"""Does a policy fit an environment? The observation/action spec checks of deployment.

A *spec* is the fields of :class:`flightsim.envs.api.SpaceSpec` (env, obs_dim, act_dim, discrete,
n_choices, obs_names, act_names), as a SpaceSpec or a plain dict (a policy sidecar's "spec").
Pure Python: imports no environment, torch or onnxruntime.
"""

from __future__ import annotations

from typing import Any

SPEC_FIELDS = ("env", "obs_dim", "act_dim", "discrete", "n_choices", "obs_names", "act_names")


def spec_as_dict(spec: Any) -> dict[str, Any]:
    """A SpaceSpec (or a dict of its fields) as a dict, name lists as lists."""
    src = spec if isinstance(spec, dict) else {k: getattr(spec, k) for k in SPEC_FIELDS if hasattr(spec, k)}
    d = dict(src)
    for k in ("obs_names", "act_names"):
        d[k] = list(d.get(k) or [])
    return d


def spec_mismatches(policy_spec: dict[str, Any], env_spec: Any) -> list[str]:
    """Human-readable differences between a policy's spec and an environment's ([] when they fit).

    Every field is reported (the message of :meth:`deploy.onnx_policy.OnnxPolicy.check`); names
    are compared only where both sides list them.
    """
    env = spec_as_dict(env_spec)
    out = []
    for k in SPEC_FIELDS:
        a, b = policy_spec.get(k), env.get(k)
        if k in ("obs_names", "act_names") and (not a or not b):
            continue
        if k == "n_choices" and not (policy_spec.get("discrete") or env.get("discrete")):
            continue
        if a != b:
            out.append(f"{k}: policy has {a!r}, environment has {b!r}")
    return out


def spec_differences(policy_spec: dict[str, Any], env_spec: Any) -> list[str]:
    """Short descriptions of how a policy's spec differs from an environment's SpaceSpec ([] if it fits).

    Name lists are compared only where the policy lists names, and reported by their first
    difference, so the message stays one short line.
    """
    out = []
    for k in ("env", "obs_dim", "act_dim", "discrete"):
        a, b = policy_spec.get(k), getattr(env_spec, k)
        if a is not None and a != b:
            out.append(f"{k} {a!r} (environment: {b!r})")
    if env_spec.discrete and policy_spec.get("discrete") and policy_spec.get("n_choices") != env_spec.n_choices:
        out.append(f"n_choices {policy_spec.get('n_choices')!r} (environment: {env_spec.n_choices!r})")
    if not out:
        for k in ("obs_names", "act_names"):
            a, b = list(policy_spec.get(k) or []), list(getattr(env_spec, k))
            if a and b and a != b:
                i = next((j for j, (x, y) in enumerate(zip(a, b, strict=False)) if x != y), min(len(a), len(b)))
                x = a[i] if i < len(a) else "<end>"
                y = b[i] if i < len(b) else "<end>"
                out.append(f"{k}[{i}] {x!r} (environment: {y!r})")
    return out


__all__ = ["SPEC_FIELDS", "spec_as_dict", "spec_differences", "spec_mismatches"]
