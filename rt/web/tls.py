"""The self-signed HTTPS option: phones only open their camera for https pages (or localhost).

:func:`ensure_certificate` makes (once) and reuses a key and a self-signed certificate in a
folder (default ``~/.cache/dancingbox/tls``, mode 0700; the key 0600), valid for
``localhost``, ``127.0.0.1``, ``::1`` and the given host names / addresses, for 825 days
(the longest some phones accept). It uses the ``cryptography`` package (installed with
aiortc); without it, ``openssl`` with fixed arguments (no shell, nothing from user input but
the subject names, passed as separate arguments). The browser warns once about the
unknown issuer; accept it on the phone to reach the page.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import os
import shutil
import ssl
import subprocess
from collections.abc import Sequence
from pathlib import Path

DEFAULT_DIR = Path.home() / ".cache" / "dancingbox" / "tls"
DAYS = 825


class TLSError(RuntimeError):
    """No certificate could be made or loaded; the text says why."""


def _names(hosts: Sequence[str]) -> list[str]:
    out = ["localhost", "127.0.0.1", "::1"]
    for h in hosts:
        if h and h not in ("0.0.0.0", "::", "*") and h not in out:
            out.append(h)
    return out


def _with_cryptography(cert: Path, key: Path, names: list[str]) -> None:
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    pk = ec.generate_private_key(ec.SECP256R1())
    sans: list[x509.GeneralName] = []
    for n in names:
        try:
            sans.append(x509.IPAddress(ipaddress.ip_address(n)))
        except ValueError:
            sans.append(x509.DNSName(n))
    subject = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "dancingbox local")])
    now = dt.datetime.now(dt.UTC)
    c = (x509.CertificateBuilder().subject_name(subject).issuer_name(subject)
         .public_key(pk.public_key()).serial_number(x509.random_serial_number())
         .not_valid_before(now - dt.timedelta(minutes=5))
         .not_valid_after(now + dt.timedelta(days=DAYS))
         .add_extension(x509.SubjectAlternativeName(sans), critical=False)
         .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
         .sign(pk, hashes.SHA256()))
    key.write_bytes(pk.private_bytes(serialization.Encoding.PEM,
                                     serialization.PrivateFormat.PKCS8,
                                     serialization.NoEncryption()))
    cert.write_bytes(c.public_bytes(serialization.Encoding.PEM))


def _with_openssl(cert: Path, key: Path, names: list[str]) -> None:
    exe = shutil.which("openssl")
    if exe is None:
        raise TLSError("neither the cryptography package nor openssl is available to make a "
                       "certificate")
    san = ",".join(("IP:" if _is_ip(n) else "DNS:") + n for n in names)
    subprocess.run([exe, "req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256",
                    "-nodes", "-days", str(DAYS), "-subj", "/CN=dancingbox local",
                    "-addext", f"subjectAltName={san}", "-keyout", str(key), "-out", str(cert)],
                   check=True, capture_output=True, timeout=60)


def _is_ip(name: str) -> bool:
    try:
        ipaddress.ip_address(name)
        return True
    except ValueError:
        return False


def ensure_certificate(folder: str | Path | None = None,
                       hosts: Sequence[str] = ()) -> tuple[Path, Path]:
    """(cert.pem, key.pem) in ``folder``, made now unless both exist already."""
    d = Path(folder) if folder else DEFAULT_DIR
    cert, key = d / "cert.pem", d / "key.pem"
    if cert.is_file() and key.is_file():
        return cert, key
    d.mkdir(mode=0o700, parents=True, exist_ok=True)
    key.touch(mode=0o600)
    os.chmod(key, 0o600)
    try:
        try:
            _with_cryptography(cert, key, _names(hosts))
        except ImportError:
            _with_openssl(cert, key, _names(hosts))
    except (OSError, subprocess.SubprocessError) as e:
        cert.unlink(missing_ok=True)
        key.unlink(missing_ok=True)
        raise TLSError(f"cannot make a certificate in {d}: {e}") from None
    return cert, key


def server_context(cert: Path, key: Path) -> ssl.SSLContext:
    ctx = ssl.create_default_context(ssl.Purpose.CLIENT_AUTH)
    try:
        ctx.load_cert_chain(str(cert), str(key))
    except (OSError, ssl.SSLError) as e:
        raise TLSError(f"cannot load {cert} / {key}: {e}") from None
    return ctx
