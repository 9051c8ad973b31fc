"""Runs an exported reward.onnx with onnxruntime on a demo file's steps and
prints as JSON how far it is from the rewards irl computed for the same
steps (`irl demos score`'s CSV); IQ-Learn's r(s, a, s') is taken with
s' = s and done = 0, as `irl demos score` takes it. Also runs onnx's checker.

    python onnx_reward_check.py REWARD_ONNX DEMOS_SAFETENSORS SCORES_CSV
"""
import csv
import json
import sys

import numpy as np
import onnx
import onnxruntime
from safetensors.numpy import load_file

onnx_path, demos_path, scores_path = sys.argv[1:4]
onnx.checker.check_model(onnx.load(onnx_path), full_check=True)
session = onnxruntime.InferenceSession(onnx_path, providers=["CPUExecutionProvider"])
demos = load_file(demos_path)
observations = demos["observations"].astype(np.float32)
inputs = {"observation": observations}
names = [i.name for i in session.get_inputs()]
action_type = next(i.type for i in session.get_inputs() if i.name == "action")
actions = demos["actions"]
inputs["action"] = actions.reshape(-1).astype(np.int64) if action_type == "tensor(int64)" else actions.astype(np.float32).reshape(len(observations), -1)
if "next_observation" in names:
    inputs["next_observation"] = observations
    inputs["done"] = np.zeros(len(observations), dtype=np.float32)
(reward,) = session.run(["reward"], inputs)
with open(scores_path) as f:
    irl_reward = np.array([float(row["learned_reward"]) for row in csv.DictReader(f)])
print(json.dumps({"rows": len(reward), "inputs": names, "error": float(np.abs(reward - irl_reward).max()), "spread": float(irl_reward.std())}))
