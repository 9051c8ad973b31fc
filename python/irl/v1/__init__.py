"""The gRPC contract of irl (package irl.v1), generated from proto/irl/v1/irl.proto
when this package is built: irl_pb2 (messages) and irl_pb2_grpc (services)."""
