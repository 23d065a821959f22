"""Loads a policy export again and again while another process writes it (tests/test_policy.py `hammer`), with
numpy_policy.py loaded as a lone file. Usage: hammer_reader.py POLICY_PY EXPORT MIN_READS MIN_VERSIONS. Prints "ready",
then, after at least MIN_READS reads that saw MIN_VERSIONS different exports, one JSON line: reads, torn (a config
of one export with the weights or normaliser of another), errors."""

import importlib.util
import json
import sys

spec = importlib.util.spec_from_file_location("standalone_policy", sys.argv[1])
mod = importlib.util.module_from_spec(spec)
spec.loader.exec_module(mod)
path, min_reads, min_versions = sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
reads = torn = 0
seen, errors = set(), []
print("ready", flush=True)
while reads < min_reads or len(seen) < min_versions:
    reads += 1
    try:
        p = mod.load_policy(path)
    except mod.PolicyError as e:
        errors.append(str(e))
        continue
    step = p.config["agent_step"]  # export i has step i, first bias i and normaliser mean[0] i
    seen.add(step)
    torn += not (p.layers[0][1][0] == step and p.normalizer["mean"][0] == step)
print(json.dumps({"reads": reads, "torn": torn, "errors": errors[:3], "n_errors": len(errors), "versions": len(seen)}))
