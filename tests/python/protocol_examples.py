"""Parses every example of docs/PROTOCOL.md: each ```textproto block as the
message type its first line names (with the generated stubs), each ```toml
block as TOML. Exits non-zero naming the block that does not parse."""

import re
import sys
import tomllib
from pathlib import Path

from google.protobuf import text_format

from irl.v1 import irl_pb2

doc = Path(sys.argv[1]).read_text()
blocks = re.findall(r"```(textproto|toml)\n(.*?)```", doc, re.S)
assert blocks, "no examples found"
counts = {"textproto": 0, "toml": 0}
for kind, body in blocks:
    if kind == "toml":
        tomllib.loads(body)
    else:
        first = body.splitlines()[0]
        match = re.match(r"# irl\.v1\.(\w+)$", first)
        assert match, f"a textproto block must start with '# irl.v1.<Message>': {first!r}"
        message = getattr(irl_pb2, match.group(1))()
        try:
            text_format.Parse(body, message)
        except text_format.ParseError as e:
            raise SystemExit(f"docs/PROTOCOL.md: a {match.group(1)} example does not parse: {e}\n{body}")
        assert message.WhichOneof("msg"), f"an empty {match.group(1)}"
    counts[kind] += 1
print(f"docs/PROTOCOL.md: {counts['textproto']} protobuf and {counts['toml']} TOML examples parse")
