"""Who may talk on the bus: plain TCP stays on loopback; across machines, mutual TLS.

A run's messages drive controllers and are recorded as the truth of what
happened, so off loopback the bus must be authenticated: every endpoint that
leaves the machine is ``tls/HOST:PORT``, and both ends present a certificate
signed by the run's CA (Zenoh mutual TLS, see `orchestrator.bus.session.tls_config`).
`check_endpoint` is the policy every process command and `cosim router` apply
before opening anything; ``--insecure`` lets plain ``tcp/`` through on a
network the user trusts.
"""

from __future__ import annotations

import functools
import ipaddress
import socket
import ssl
from dataclasses import dataclass
from pathlib import Path

from plant_fmu.bounded_files import MIB, read_regular

# never leave the machine: a Unix socket or pipe is a file. (vsock/ is not here: it links a
# virtual machine and its host, which are different machines to this policy.)
LOCAL_SCHEMES = ("unixsock-stream", "unixpipe")
LOCALHOST = "localhost"


class EndpointRefused(ValueError):
    """An endpoint the policy does not allow, or TLS files that cannot be used; one line."""


@dataclass(frozen=True, slots=True)
class TlsFiles:
    """The three PEM files of one process's identity on a TLS bus."""

    ca: Path    # the run's CA certificate: peers' certificates must be signed by it
    cert: Path  # this process's certificate (signed by the CA; SAN = the host's names/IPs)
    key: Path   # its private key

    def options(self) -> list[str]:
        """The command-line options of a cosim process with this identity."""
        return ["--tls-ca", str(self.ca), "--tls-cert", str(self.cert), "--tls-key", str(self.key)]


def scheme_and_host(endpoint: str) -> tuple[str, str]:
    """('tcp', '10.0.0.1') for 'tcp/10.0.0.1:7447', ('tcp', '::1') for 'tcp/[::1]:7447';
    '' scheme when there is no '/'."""
    if "/" not in endpoint:
        return "", endpoint
    scheme, address = endpoint.split("/", 1)
    address = address.split("?", 1)[0].split("#", 1)[0]
    if address.startswith("["):  # [IPv6]:port
        host = address[1:].split("]", 1)[0]
    elif address.count(":") == 1:  # host:port
        host = address.split(":", 1)[0]
    else:  # a bare host, or a bare IPv6 address
        host = address
    return scheme.lower(), host


@functools.cache
def _localhost_is_loopback() -> bool:
    """Whether 'localhost' resolves, here, to loopback addresses only (asked once per process)."""
    try:
        infos = socket.getaddrinfo(LOCALHOST, None)
    except OSError:
        return False
    return bool(infos) and all(_is_loopback_ip(info[4][0]) for info in infos)


def _is_loopback_ip(text: str) -> bool:
    """127.0.0.0/8, ::1, and 127.x written as an IPv4-mapped IPv6 address; False if not an IP."""
    try:
        ip = ipaddress.ip_address(text.split("%", 1)[0])  # an IPv6 zone (%lo) names no other host
    except ValueError:
        return False
    if isinstance(ip, ipaddress.IPv6Address) and ip.ipv4_mapped is not None:
        ip = ip.ipv4_mapped
    return ip.is_loopback


def is_loopback(endpoint: str) -> bool:
    """Whether a Zenoh endpoint such as tcp/127.0.0.1:7447 names this machine's loopback.

    By address, not by spelling: a loopback IP literal, or 'localhost' when it resolves to
    loopback only. Any other host name is another machine, whatever it starts with
    (127.evil.example is a name, not 127.0.0.0/8).
    """
    _, host = scheme_and_host(endpoint)
    if host.lower() == LOCALHOST:
        return _localhost_is_loopback()
    return _is_loopback_ip(host)


def is_local(endpoint: str) -> bool:
    """Whether traffic to/from this endpoint stays on this machine."""
    scheme, _ = scheme_and_host(endpoint)
    return scheme in LOCAL_SCHEMES or is_loopback(endpoint)


def tls_files(ca: Path | str | None, cert: Path | str | None, key: Path | str | None) -> TlsFiles | None:
    """The --tls-ca/--tls-cert/--tls-key options as TlsFiles: None if none given, refused if some only."""
    given = {"--tls-ca": ca, "--tls-cert": cert, "--tls-key": key}
    if not any(given.values()):
        return None
    missing = [name for name, value in given.items() if not value]
    if missing:
        raise EndpointRefused(f"{', '.join(missing)} missing: TLS needs all of --tls-ca, --tls-cert "
                              "and --tls-key")
    return TlsFiles(Path(ca), Path(cert), Path(key))  # type: ignore[arg-type]


def check_tls_files(tls: TlsFiles) -> None:
    """Refuse files that are missing, unreadable, not PEM, or a key that does not match its certificate."""
    for option, path, marker in (("--tls-ca", tls.ca, "CERTIFICATE"), ("--tls-cert", tls.cert, "CERTIFICATE"),
                                 ("--tls-key", tls.key, "PRIVATE KEY")):
        try:  # a regular file of at most 1 MiB: a FIFO or /dev/zero is refused before reading
            text = read_regular(path, MIB).decode(errors="replace")
        except OSError as exc:  # plant_fmu.bounded_files.FileRefused included
            raise EndpointRefused(f"{option} {path}: cannot read it ({exc.strerror or exc})") from None
        if f"{marker}-----" not in text:  # BEGIN CERTIFICATE, BEGIN [EC |RSA ]PRIVATE KEY
            raise EndpointRefused(f"{option} {path}: not a PEM {marker.lower()}")
    context = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
    try:
        context.load_verify_locations(cafile=str(tls.ca))
    except (ssl.SSLError, OSError) as exc:
        raise EndpointRefused(f"--tls-ca {tls.ca}: not a usable CA certificate ({exc})") from None
    try:
        context.load_cert_chain(certfile=str(tls.cert), keyfile=str(tls.key))
    except (ssl.SSLError, OSError) as exc:
        raise EndpointRefused(f"--tls-cert {tls.cert} / --tls-key {tls.key}: the key does not fit the "
                              f"certificate, or one is unusable ({exc})") from None


def check_endpoint(endpoint: str, tls: TlsFiles | None, insecure: bool = False,
                   option: str = "--endpoint", mesh: bool = False) -> None:
    """The bus policy, applied before any session opens; raises EndpointRefused with one line.

    - ``tls/...``: needs the three TLS files, readable and matching;
    - plain ``tcp/`` (or any other unencrypted link) on loopback: allowed;
    - plain off loopback: refused unless ``insecure``;
    - ``mesh``: the TLS files are the peer's identity on its links to other peers, whatever
      the router's endpoint is.
    """
    scheme, host = scheme_and_host(endpoint)
    if not scheme or not host:
        raise EndpointRefused(f"{option} {endpoint}: not a Zenoh endpoint such as tls/HOST:7447")
    if scheme == "tls":
        if tls is None:
            raise EndpointRefused(f"{option} {endpoint}: a tls/ endpoint needs --tls-ca, --tls-cert "
                                  "and --tls-key")
        check_tls_files(tls)
        return
    if tls is not None and mesh:
        check_tls_files(tls)
    elif tls is not None:
        raise EndpointRefused(f"{option} {endpoint}: --tls-ca/--tls-cert/--tls-key given but the endpoint "
                              f"is {scheme}/, not tls/")
    if is_local(endpoint) or insecure:
        return
    raise EndpointRefused(
        f"{option} {endpoint}: refusing unauthenticated {scheme}/ off loopback; use "
        f"tls/{endpoint.split('/', 1)[1]} with --tls-ca, --tls-cert and --tls-key "
        "(docs/MULTIHOST.md), or --insecure on a network you trust")
