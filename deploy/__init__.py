"""Deployment: run an exported policy where it flies, without torch or training code.

- :mod:`deploy.onnx_policy`: ``load_policy(path, env_spec)``: the ONNX file and its sidecar, read
  with onnxruntime + numpy only, refused on a spec mismatch;
- :mod:`deploy.spec`: does a policy's observation/action spec fit an environment's.

The autopilot (:mod:`autopilot.policy_pilot`), the training package (:mod:`policies.export` writes
what this reads) and the experiment pipeline import it; it imports only :mod:`flightsim`-level code
(tests/test_layering.py).
"""
