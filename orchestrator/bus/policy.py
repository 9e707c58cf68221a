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

import ssl
from dataclasses import dataclass
from pathlib import Path

LOCAL_SCHEMES = ("unixsock-stream", "unixpipe", "vsock")  # never leave the machine


class EndpointRefused(ValueError):
    """An endpoint the policy does not allow, or TLS files that cannot be used; one line."""


@dataclass(frozen=True, slots=True)
class TlsFiles:
    """The three PEM files of one process's identity on a TLS bus."""

    ca: Path    # the run's CA certificate: peers' certificates must be signed by it
    cert: Path  # this process's certificate (signed by the CA; SAN = the host's names/IPs)
    key: Path   # its private key


def scheme_and_host(endpoint: str) -> tuple[str, str]:
    """('tcp', '10.0.0.1') for 'tcp/10.0.0.1:7447'; '' scheme when there is no '/'."""
    if "/" not in endpoint:
        return "", endpoint
    scheme, address = endpoint.split("/", 1)
    address = address.split("?", 1)[0].split("#", 1)[0]
    host = address.rsplit(":", 1)[0] if ":" in address else address
    return scheme.lower(), host.strip("[]")


def is_loopback(endpoint: str) -> bool:
    """Whether a Zenoh endpoint such as tcp/127.0.0.1:7447 names this machine's loopback."""
    host = endpoint.split("/", 1)[-1].rsplit(":", 1)[0].strip("[]")
    return host in ("localhost", "::1") or host.startswith("127.")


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
        try:
            text = path.read_text(errors="replace")
        except OSError as exc:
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
                   option: str = "--endpoint") -> None:
    """The bus policy, applied before any session opens; raises EndpointRefused with one line.

    - ``tls/...``: needs the three TLS files, readable and matching;
    - plain ``tcp/`` (or any other unencrypted link) on loopback: allowed;
    - plain off loopback: refused unless ``insecure``.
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
    if tls is not None:
        raise EndpointRefused(f"{option} {endpoint}: --tls-ca/--tls-cert/--tls-key given but the endpoint "
                              f"is {scheme}/, not tls/")
    if is_local(endpoint) or insecure:
        return
    raise EndpointRefused(
        f"{option} {endpoint}: refusing unauthenticated {scheme}/ off loopback; use "
        f"tls/{endpoint.split('/', 1)[1]} with --tls-ca, --tls-cert and --tls-key "
        "(README.md, Several machines), or --insecure on a network you trust")
