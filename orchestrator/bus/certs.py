"""The peer mesh's identities: a certificate authority made for one run, and a certificate per
participant signed by it (docs/ARCHITECTURE.md, "The peer mesh").

On a direct link between two peers no router checks who sent what. With mutual TLS each side
of a link knows the other's participant name, the common name of its certificate, and holds it
to the run's rules by that name (`orchestrator.bus.access.peer_access_control`), whichever side
dialled. A password cannot do that: Zenoh's password check runs one way, the listener checking
the side that dials (scripts/peer_access_probe.py).

The CA's key never leaves this process's memory: nobody can sign another certificate for the
run, so only the processes the launcher started can link to its peers. Each participant's key
is written, readable by its owner only, into the run's private folder.
"""

from __future__ import annotations

import datetime
import ipaddress
from pathlib import Path

from orchestrator.bus.access import write_private
from orchestrator.bus.policy import TlsFiles
from orchestrator.errors import UsageError

CERTIFICATE_DAYS = 30  # longer than any run; the CA's key is gone once the launcher exits
CA_NAME = "cosim run CA"


def _crypto():  # type: ignore[no-untyped-def]
    """The parts of the `cryptography` package used here; one line if it is not installed."""
    try:
        from cryptography import x509
        from cryptography.hazmat.primitives import hashes, serialization
        from cryptography.hazmat.primitives.asymmetric import ec
        from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID
    except ImportError:
        raise UsageError("--mesh makes a certificate for each process with the "
                         "cryptography package: pip install 'cosim[mesh]'") from None
    return x509, hashes, serialization, ec, ExtendedKeyUsageOID, NameOID


def check_installed() -> None:
    """Refuse `--mesh` in one line, before anything starts, where no certificate can be made."""
    _crypto()


def resolve_mesh(mesh: bool | None, realtime: bool) -> tuple[bool, str | None]:
    """Whether a run's processes are a peer mesh, and a warning if the default could not be had.

    Asked for (True, False), it is what was asked (True refused in one line where the
    certificates cannot be made). Left to the default (None), a run paced in real time is a
    mesh: one hop instead of two is what holds shorter periods (docs/REALTIME.md, "The peer
    mesh"), and the mesh keeps identity by certificate (docs/MULTIHOST.md). Where the
    certificates cannot be made (no `cryptography`), it runs through the router and says so.
    `cosim run` and the bench's real-time probes both ask it, so the bench paces what the
    command would."""
    if mesh is False or (mesh is None and not realtime):
        return False, None
    try:
        check_installed()
    except UsageError as exc:
        if mesh:  # asked for: refused in one line, before anything starts
            raise
        return False, f"warning: {exc}; --realtime runs through the router instead"
    return True, None


def run_certificates(folder: Path, names: list[str]) -> dict[str, TlsFiles]:
    """A CA for this run and, for each of ``names``, a key and a certificate whose common name
    is the participant's name, valid for loopback (127.0.0.1, localhost): name -> its files."""
    x509, hashes, serialization, ec, usage, oid = _crypto()
    now = datetime.datetime.now(datetime.UTC)
    valid = (now - datetime.timedelta(minutes=5), now + datetime.timedelta(days=CERTIFICATE_DAYS))
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = x509.Name([x509.NameAttribute(oid.COMMON_NAME, CA_NAME)])
    ca = (x509.CertificateBuilder().subject_name(ca_name).issuer_name(ca_name)
          .public_key(ca_key.public_key()).serial_number(x509.random_serial_number())
          .not_valid_before(valid[0]).not_valid_after(valid[1])
          .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
          .add_extension(x509.KeyUsage(False, False, False, False, False, True, True, False, False),
                         critical=True)
          .sign(ca_key, hashes.SHA256()))
    ca_path = folder / "ca.pem"
    ca_path.write_bytes(ca.public_bytes(serialization.Encoding.PEM))
    loopback = x509.SubjectAlternativeName([x509.IPAddress(ipaddress.ip_address("127.0.0.1")),
                                            x509.DNSName("localhost")])
    identities = {}
    for name in names:
        key = ec.generate_private_key(ec.SECP256R1())
        cert = (x509.CertificateBuilder()
                .subject_name(x509.Name([x509.NameAttribute(oid.COMMON_NAME, name)]))
                .issuer_name(ca_name).public_key(key.public_key())
                .serial_number(x509.random_serial_number())
                .not_valid_before(valid[0]).not_valid_after(valid[1])
                .add_extension(loopback, critical=False)
                .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                .add_extension(x509.ExtendedKeyUsage([usage.SERVER_AUTH, usage.CLIENT_AUTH]),
                               critical=False)
                .sign(ca_key, hashes.SHA256()))
        files = TlsFiles(ca=ca_path, cert=folder / f"{name}.pem", key=folder / f"{name}.key")
        files.cert.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
        write_private(files.key, key.private_bytes(
            serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
            serialization.NoEncryption()).decode("ascii"))
        identities[name] = files
    return identities
