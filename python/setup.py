"""Builds the package with its gRPC stubs generated from the repository's
proto/irl/v1/irl.proto, so the stubs always match the server they talk to.

The generated modules are irl/v1/irl_pb2.py and irl/v1/irl_pb2_grpc.py:
the proto's path under proto/ (irl/v1/) is the package path, which keeps
the generated imports (`from irl.v1 import irl_pb2`) stable.
"""

import os
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

HERE = Path(__file__).resolve().parent
PROTO_ROOT = HERE.parent / "proto"
PROTO = PROTO_ROOT / "irl" / "v1" / "irl.proto"


class BuildWithStubs(build_py):
    def run(self):
        super().run()
        if not PROTO.exists():
            raise SystemExit(f"irl: {PROTO} not found: build the package from the irl repository (pip install ./python)")
        from grpc_tools import protoc

        out = Path(self.build_lib).resolve()
        args = ["protoc", f"-I{PROTO_ROOT}", f"--python_out={out}", f"--grpc_python_out={out}", str(PROTO.relative_to(PROTO_ROOT))]
        cwd = os.getcwd()
        try:
            os.chdir(PROTO_ROOT)
            if protoc.main(args) != 0:
                raise SystemExit("irl: protoc failed on " + str(PROTO))
        finally:
            os.chdir(cwd)


setup(cmdclass={"build_py": BuildWithStubs})
