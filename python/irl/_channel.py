"""The gRPC channel to an irl server, as the CLI and the Rust worker make it:
http:// plaintext, https:// TLS (with a CA file to trust), a bearer token
on every call, HTTP/2 keepalive pings, and the protocol's message size."""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional, Tuple, Union

import grpc

# irl_proto::MAX_MESSAGE_BYTES: what one message may carry either way.
MAX_MESSAGE_BYTES = 256 << 20

PathLike = Union[str, Path]


def target_of(server: str) -> Tuple[str, bool]:
    """(host:port, TLS) of an http:// or https:// URL (or a bare host:port)."""
    for scheme, tls in (("https://", True), ("http://", False)):
        if server.startswith(scheme):
            return server[len(scheme) :].rstrip("/"), tls
    if "://" in server:
        raise ValueError(f"server {server!r}: use http://HOST:PORT or https://HOST:PORT")
    return server, False


def channel(
    server: str,
    tls_ca: Optional[PathLike] = None,
    tls_cert: Optional[PathLike] = None,
    tls_key: Optional[PathLike] = None,
    keepalive_seconds: float = 10.0,
) -> grpc.Channel:
    target, tls = target_of(server)
    options = [
        ("grpc.max_receive_message_length", MAX_MESSAGE_BYTES),
        ("grpc.max_send_message_length", MAX_MESSAGE_BYTES),
        ("grpc.keepalive_time_ms", int(keepalive_seconds * 1000)),
        ("grpc.keepalive_timeout_ms", int(keepalive_seconds * 2000)),
        ("grpc.keepalive_permit_without_calls", 1),
        ("grpc.http2.max_pings_without_data", 0),
    ]
    if not tls:
        if tls_ca or tls_cert or tls_key:
            raise ValueError(f"TLS files given for {server}: a TLS server's URL starts with https://")
        return grpc.insecure_channel(target, options=options)
    if tls_ca is None:
        raise ValueError(f"{server} is https://: give the CA that signed the server's certificate (tls_ca=...)")
    read = lambda p: Path(p).read_bytes() if p else None  # noqa: E731
    credentials = grpc.ssl_channel_credentials(root_certificates=read(tls_ca), private_key=read(tls_key), certificate_chain=read(tls_cert))
    return grpc.secure_channel(target, credentials, options=options)


def metadata(token: Optional[str]) -> List[Tuple[str, str]]:
    return [("authorization", f"Bearer {token.strip()}")] if token else []


def read_token(token: Optional[str], token_file: Optional[PathLike]) -> Optional[str]:
    if token and token_file:
        raise ValueError("give a token or a token file, not both")
    return Path(token_file).read_text().strip() if token_file else token
