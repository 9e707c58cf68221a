"""A throwaway certificate authority for tests, made with the openssl command line.

The same commands as docs/MULTIHOST.md, "Certificates": one CA, then per host a
key and a certificate signed by the CA whose subjectAltName carries the host's
IP addresses (Zenoh checks the router's name on connect, and with mutual TLS the
router checks the client's certificate against the same CA).
"""

from __future__ import annotations

import secrets
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class HostCert:
    ca: Path
    cert: Path
    key: Path

    def options(self) -> list[str]:
        """The command-line options of a cosim process using this identity."""
        return ["--tls-ca", str(self.ca), "--tls-cert", str(self.cert), "--tls-key", str(self.key)]


def have_openssl() -> bool:
    return shutil.which("openssl") is not None


def _openssl(*args: str, cwd: Path) -> None:
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True, timeout=60)


def make_ca(folder: Path, name: str = "cosim-test-ca") -> tuple[Path, Path]:
    """A self-signed CA in FOLDER: (ca.pem, ca.key)."""
    folder = folder.resolve()
    folder.mkdir(parents=True, exist_ok=True)
    _openssl("req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
             "-keyout", "ca.key", "-out", "ca.pem", "-days", "2", "-subj", f"/CN={name}",
             "-addext", "basicConstraints=critical,CA:TRUE",
             "-addext", "keyUsage=critical,keyCertSign,cRLSign", cwd=folder)
    return folder / "ca.pem", folder / "ca.key"


def make_host_cert(ca: tuple[Path, Path], folder: Path, name: str, ips: list[str],
                   dns: list[str] | None = None) -> HostCert:
    """Key and certificate for NAME, signed by CA, valid for the given IPs (and DNS names)."""
    ca_pem, ca_key = ca[0].resolve(), ca[1].resolve()
    folder = folder.resolve()
    folder.mkdir(parents=True, exist_ok=True)
    san = ",".join([f"IP:{ip}" for ip in ips] + [f"DNS:{d}" for d in (dns or [name])])
    ext = folder / f"{name}.ext"
    ext.write_text(f"subjectAltName={san}\nbasicConstraints=CA:FALSE\n"
                   "keyUsage=critical,digitalSignature,keyEncipherment\n"
                   "extendedKeyUsage=serverAuth,clientAuth\n")
    _openssl("req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
             "-keyout", f"{name}.key", "-out", f"{name}.csr", "-subj", f"/CN={name}", cwd=folder)
    _openssl("x509", "-req", "-in", f"{name}.csr", "-CA", str(ca_pem), "-CAkey", str(ca_key),
             "-set_serial", str(secrets.randbits(63)), "-out", f"{name}.pem", "-days", "2",
             "-extfile", str(ext), cwd=folder)
    return HostCert(ca_pem, folder / f"{name}.pem", folder / f"{name}.key")
