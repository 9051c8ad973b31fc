"""Runs an exported policy.onnx with onnxruntime on the observations of a demo
file that irl recorded with the same policy, deterministic, and prints as JSON
how far the graph is from irl: `action` against the actions irl took, and the
distribution (`log_probs`, or `mean` and `log_std`) against irl's numpy
runtime (irl.policy.Policy, float64). Also runs onnx's own model checker.

    python onnx_check.py POLICY_ONNX POLICY_SAFETENSORS DEMOS_SAFETENSORS
"""
import json
import sys

import numpy as np
import onnx
import onnxruntime
from safetensors.numpy import load_file

from irl.policy import Policy

onnx_path, policy_path, demos_path = sys.argv[1:4]
onnx.checker.check_model(onnx.load(onnx_path), full_check=True)
session = onnxruntime.InferenceSession(onnx_path, providers=["CPUExecutionProvider"])
demos = load_file(demos_path)
observations = demos["observations"].astype(np.float32)
outputs = {o.name: v for o, v in zip(session.get_outputs(), session.run(None, {"observation": observations}))}
policy = Policy.load(policy_path)
first, log_std = policy.distribution(observations)
report = {"rows": len(observations), "outputs": sorted(outputs)}
if log_std is None:
    report["action_mismatches"] = int((outputs["action"] != demos["actions"].reshape(-1)).sum())
    report["action_dtype"] = str(outputs["action"].dtype)
    report["log_probs_error"] = float(np.abs(outputs["log_probs"] - first).max())
else:
    report["action_error"] = float(np.abs(outputs["action"] - demos["actions"].reshape(outputs["action"].shape)).max())
    report["mean_error"] = float(np.abs(outputs["mean"] - first).max())
    report["log_std_error"] = float(np.abs(outputs["log_std"] - log_std).max())
print(json.dumps(report))
