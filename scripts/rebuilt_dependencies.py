"""Reads cargo's JSON messages (--message-format=json...) on stdin and prints
the third-party crates cargo compiled rather than found fresh, space-separated
(nothing when there are none). scripts/test.sh uses it to check that the lean
client's build reuses the full build's dependencies."""
import json
import sys

rebuilt = set()
for line in sys.stdin:
    try:
        message = json.loads(line)
    except json.JSONDecodeError:
        continue
    if message.get("reason") != "compiler-artifact" or message.get("fresh", True):
        continue
    package = message.get("package_id", "")
    # This workspace's crates are path packages: they are expected to compile.
    if not package.startswith("path+file://"):
        rebuilt.add(message.get("target", {}).get("name", package))
print(" ".join(sorted(rebuilt)))
