"""Reaching Ray for train.rllib: probe a cluster's address before Ray is asked to connect,
and start or join Ray with one connection attempt.

`check_address` tells a Ray head's gRPC port from anything else within seconds (ray.init
would retry for minutes); `init_ray` connects, or starts a local Ray, and turns a failed
connection into ClusterUnreachableError with Ray's message.
"""

from __future__ import annotations

import contextlib
import os
import socket
import time


class ClusterUnreachableError(ConnectionError):
    """--address names no Ray cluster one can connect to: nothing answers there, something
    that is not a Ray head answers, or ray.init could not connect."""


# What a client sends first on an HTTP/2 connection (RFC 9113, section 3.4): the connection
# preface and a SETTINGS frame, here an empty one (length 0, type 0x4, no flags, stream 0).
HTTP2_PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n"
HTTP2_EMPTY_SETTINGS = b"\x00\x00\x00\x04\x00\x00\x00\x00\x00"
HTTP2_SETTINGS = 0x4
# Ray's own knobs that bound ray.init(address=HOST:PORT) once the probe passed, each set only
# if the environment does not set it: one GCS connection attempt (Ray's default, 20 of them
# about 40 s each, kept a driver waiting for minutes), and 10 s, not 30 s, for the GCS to
# answer that attempt. RAY_py_gcs_connect_timeout_s is read when ray is imported: main()
# sets it beforehand; RAY_gcs_server_port_wait_time_s is read by ray.init itself.
RAY_CONNECT_ATTEMPTS = ("RAY_gcs_server_port_wait_time_s", "1")
RAY_GCS_CONNECT_TIMEOUT = ("RAY_py_gcs_connect_timeout_s", "10")


def _split_address(address: str) -> tuple[str, int]:
    """(host, port) of HOST:PORT or ray://HOST:PORT; [IPv6] hosts lose their brackets."""
    target = address.removeprefix("ray://")
    host, sep, port = target.rpartition(":")
    if not sep or not host or not port.isdigit():
        raise ValueError(f"--address: expected HOST:PORT (or ray://HOST:PORT), got {address!r}")
    return host.strip("[]"), int(port)


def _read_upto(sock: socket.socket, n: int, deadline: float) -> bytes:
    """Up to n bytes from sock: fewer if the peer closes first; raises TimeoutError when the
    deadline (time.monotonic()) passes before n bytes came."""
    data = b""
    while len(data) < n:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            raise TimeoutError
        sock.settimeout(remaining)
        chunk = sock.recv(n - len(data))
        if not chunk:
            break
        data += chunk
    return data


def _is_http2_settings(header: bytes) -> bool:
    """Whether 9 bytes are the header of a server's first HTTP/2 frame: SETTINGS (type 0x4),
    not an acknowledgement (flag 0x1 clear), on stream 0, its length a multiple of 6."""
    if len(header) != 9:
        return False
    length = int.from_bytes(header[:3], "big")
    stream = int.from_bytes(header[5:9], "big") & 0x7FFF_FFFF
    return header[3] == HTTP2_SETTINGS and not header[4] & 0x1 and stream == 0 and length % 6 == 0


def _tls_enabled() -> bool:
    """Whether Ray's gRPC uses TLS here (RAY_USE_TLS, read as Ray reads it)."""
    return os.environ.get("RAY_USE_TLS", "0").lower() in ("1", "true")


def _http2_refusal(sock: socket.socket, timeout: float) -> str | None:
    """None when the peer of a connected sock answers the HTTP/2 client preface and an empty
    SETTINGS frame with a SETTINGS frame within `timeout` seconds; else what it did instead."""
    deadline = time.monotonic() + timeout
    try:
        sock.sendall(HTTP2_PREFACE + HTTP2_EMPTY_SETTINGS)
        header = _read_upto(sock, 9, deadline)
    except TimeoutError:
        return f"it accepted a connection but sent nothing back within {timeout:g} s"
    except OSError as exc:
        return f"it broke the connection ({exc})"
    if _is_http2_settings(header):
        return None
    if not header:
        return "it closed the connection without answering"
    sock.settimeout(0.2)
    with contextlib.suppress(OSError):  # a little more of the answer, for the message
        header += sock.recv(40 - len(header))
    first_line = header.split(b"\n")[0].strip()
    return f"it answered {first_line!r}"


def check_address(address: str, timeout: float = 5.0) -> None:
    """Raise ClusterUnreachableError within about 2 * `timeout` seconds (connection, answer)
    unless host:port of a Ray address answers as a Ray head's port does; Ray is neither
    started nor imported.

    A Ray head's GCS port (and the Ray Client server of ray://) is a gRPC server, i.e. HTTP/2:
    the probe sends the HTTP/2 client preface and an empty SETTINGS frame and requires the
    first bytes back to be the header of a SETTINGS frame. A closed port, a listener that
    answers otherwise (an HTTP/1.x server answers "HTTP/1." text or closes) or one that stays
    silent fails here, in one message, where ray.init(address=...) would retry for minutes.
    It tells gRPC from the rest, not a GCS from other gRPC servers (a raylet's port passes).
    With RAY_USE_TLS set only the TCP connection is checked (the GCS then speaks TLS first).
    "auto" and "local" are left to Ray.
    """
    if address in ("auto", "local"):
        return
    host, port = _split_address(address)
    try:
        sock = socket.create_connection((host, port), timeout=timeout)
    except OSError as exc:
        raise ClusterUnreachableError(
            f"no Ray cluster answers at {address} ({exc}); start one with "
            f"`ray start --head --port={port}` or leave out --address to run Ray locally"
        ) from None
    with sock:
        refusal = None if _tls_enabled() else _http2_refusal(sock, timeout)
    if refusal is not None:
        raise ClusterUnreachableError(
            f"{address} is not a Ray cluster: {refusal}, where a Ray head's GCS port answers "
            f"gRPC (HTTP/2) at once; give the address `ray start --head` prints, or leave out "
            f"--address to run Ray locally"
        )


def init_ray(address: str | None, num_cpus: int, env_vars: dict[str, str]) -> bool:
    """Connect to the cluster at `address`, or start Ray locally; False when Ray was already
    initialized in this process (then the caller leaves it running).

    With an address, check_address probes it first, ray.init makes one connection attempt
    (RAY_CONNECT_ATTEMPTS, unless the environment sets that knob) and a failure of ray.init
    to connect raises ClusterUnreachableError with Ray's message.
    """
    import ray

    if ray.is_initialized():
        return False
    runtime_env = {"env_vars": env_vars}
    if address is None:
        ray.init(
            address="local",  # a new local instance, even if a cluster runs on this machine
            num_cpus=num_cpus,
            include_dashboard=False,
            log_to_driver=False,
            runtime_env=runtime_env,
        )
        return True
    check_address(address)
    knob, value = RAY_CONNECT_ATTEMPTS
    preset = knob in os.environ
    os.environ.setdefault(knob, value)
    try:
        ray.init(address=address, log_to_driver=False, runtime_env=runtime_env)
    except (OSError, RuntimeError) as exc:  # Ray raises ConnectionError or RuntimeError
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ClusterUnreachableError(
            f"could not connect to the Ray cluster at {address}: {first}"
        ) from None
    finally:
        if not preset:
            del os.environ[knob]
    return True
