"""Identities of a mission: a certificate authority, one certificate per role, and the roles file.

``swarm certs init DIR`` writes::

    DIR/ca.pem            the CA certificate (public: every machine gets it)
    DIR/ca.key            the CA's private key (0600; keep it on the machine that signs)
    DIR/<role>.pem/.key   one certificate and private key (0600) per role:
                          hub, sim, agents-0, agents-1, ..., viewer-0, ...
    DIR/roles.json        role -> robot ids (public), read by the hub to build its access control

A role's certificate names the role as its common name: the hub's access control
(:func:`transport.access.access_control`) binds what each certificate may publish, subscribe
and query to it. Every certificate names ``localhost``, ``127.0.0.1``, ``::1`` and the
``--host`` names and addresses, because a client checks that the hub's certificate names the
address it dials. ``docs/security.md`` explains the threat model and the commands.
"""

from __future__ import annotations

import datetime
import ipaddress
import json
import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from swarm.errors import OutputError, UsageError
from transport import keys
from transport.bus_config import TlsFiles

__all__ = [
    "CA_FILE",
    "ROLES_FILE",
    "Roles",
    "init_certs",
    "load_roles",
    "role_files",
]

CA_FILE = "ca.pem"
CA_KEY_FILE = "ca.key"
ROLES_FILE = "roles.json"
ROLES_FORMAT = 1
HUB, SIM = "hub", "sim"
_AGENTS = re.compile(r"^agents-\d{1,6}$")
_VIEWER = re.compile(r"^viewer-\d{1,6}$")
MAX_VIEWERS = 1000
MAX_HOSTS = 64


@dataclass(frozen=True)
class Roles:
    """The roles of a certificate directory (``roles.json``).

    Attributes:
        agents: agents role -> the robot ids it hosts (disjoint sets).
        viewers: the read-only roles.
        hosts: the extra names and addresses every certificate names.
    """

    agents: Mapping[str, tuple[int, ...]]
    viewers: tuple[str, ...] = ()
    hosts: tuple[str, ...] = ()

    @property
    def names(self) -> list[str]:
        """Every role with a certificate: hub, sim, the agents, the viewers."""
        return [HUB, SIM, *self.agents, *self.viewers]

    def agents_for(self, robots: Sequence[int]) -> str | None:
        """The agents role that hosts exactly ``robots``, or None."""
        wanted = tuple(sorted(set(robots)))
        for name, ids in self.agents.items():
            if tuple(ids) == wanted:
                return name
        return None

    def access_control(self) -> dict[str, Any]:
        """The hub's access control for these roles (default deny)."""
        from transport.access import access_control

        return access_control(dict(self.agents), sim=(SIM,), viewers=self.viewers)

    def to_json(self) -> dict[str, Any]:
        return {
            "format": ROLES_FORMAT,
            "roles": {
                HUB: {"kind": "hub"},
                SIM: {"kind": "sim"},
                **{n: {"kind": "agents", "robots": list(ids)} for n, ids in self.agents.items()},
                **{n: {"kind": "viewer"} for n in self.viewers},
            },
            "hosts": list(self.hosts),
        }


def _check_groups(agents: Sequence[Sequence[int]]) -> dict[str, tuple[int, ...]]:
    out: dict[str, tuple[int, ...]] = {}
    owner: dict[int, int] = {}
    for k, ids in enumerate(agents):
        group = tuple(sorted({int(i) for i in ids}))
        if not group:
            raise UsageError(f"--agents group {k} names no robot")
        for i in group:
            if i in owner:
                raise UsageError(
                    f"robot {i} is in two --agents groups ({owner[i]} and {k}); each robot "
                    "belongs to one host"
                )
            owner[i] = k
        out[f"agents-{k}"] = group
    return out


def _check_hosts(hosts: Sequence[str]) -> tuple[str, ...]:
    if len(hosts) > MAX_HOSTS:
        raise UsageError(f"at most {MAX_HOSTS} --host values (got {len(hosts)})")
    out = []
    for h in hosts:
        h = h.strip().strip("[]")
        try:
            out.append(str(ipaddress.ip_address(h)))
            continue
        except ValueError:
            pass
        labels = h.rstrip(".").split(".")
        if not h or len(h) > 253 or not all(re.fullmatch(r"[A-Za-z0-9-]{1,63}", x) for x in labels):
            raise UsageError(f"--host {h!r} is neither an IP address nor a DNS name")
        out.append(h.rstrip(".").lower())
    return tuple(dict.fromkeys(out))


def init_certs(
    directory: Path,
    agents: Sequence[Sequence[int]],
    *,
    hosts: Sequence[str] = (),
    viewers: int = 1,
    days: int = 365,
    force: bool = False,
) -> list[Path]:
    """Make a CA and one certificate per role in ``directory``, and ``roles.json``.

    Keys are EC P-256. The CA certificate is a CA (basic constraints critical, key usage
    ``keyCertSign``), valid ``days``; each role's certificate is not a CA, is valid for TLS
    servers and clients, and names ``localhost``, ``127.0.0.1``, ``::1`` and ``hosts``.
    Private keys are created with mode 0600 (never readable by others, not even briefly).

    Args:
        directory: where to write (created with mode 0700 if missing).
        agents: the robot ids of each agents host: ``agents[k]`` -> role ``agents-k``.
        hosts: extra DNS names or IP addresses clients will dial the hub at.
        viewers: how many read-only roles (``viewer-0``, ...).
        days: validity of every certificate.
        force: replace an existing CA in ``directory`` (earlier certificates stop working).

    Returns:
        The files written.

    Raises:
        UsageError: overlapping or empty agents groups, a bad host, a bad count.
        OutputError: ``directory`` already holds a CA (without ``force``), or is not writable.
    """
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    groups = _check_groups(agents)
    if not groups:
        raise UsageError("give at least one --agents group of robot ids, e.g. --agents 0-4")
    names = _check_hosts(hosts)
    if not 0 <= viewers <= MAX_VIEWERS:
        raise UsageError(f"--viewers must be in 0..{MAX_VIEWERS} (got {viewers})")
    if not 1 <= days <= 36500:
        raise UsageError(f"--days must be in 1..36500 (got {days})")
    roles = Roles(groups, tuple(f"viewer-{i}" for i in range(viewers)), names)
    directory = Path(directory)
    if directory.exists() and not directory.is_dir():
        raise OutputError(f"{directory} exists and is not a directory")
    if (directory / CA_FILE).exists() and not force:
        raise OutputError(
            f"{directory} already holds a CA ({CA_FILE}); pass --force to replace it (every "
            "certificate it signed stops working) or choose another directory"
        )
    try:
        directory.mkdir(mode=0o700, parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"cannot create {directory}: {exc.strerror or exc}") from None
    if not os.access(directory, os.W_OK | os.X_OK):
        raise OutputError(f"{directory} is not writable")

    now = datetime.datetime.now(datetime.UTC)
    start, end = now - datetime.timedelta(minutes=5), now + datetime.timedelta(days=days)
    written: list[Path] = []

    def write(name: str, data: bytes, private: bool) -> None:
        path = directory / name
        tmp = directory / f".{name}.tmp"
        with open(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600), "wb") as fh:
            fh.write(data)
        if not private:
            os.chmod(tmp, 0o644)
        os.replace(tmp, path)
        written.append(path)

    def key_pem(key: Any) -> bytes:
        return key.private_bytes(
            serialization.Encoding.PEM,
            serialization.PrivateFormat.PKCS8,
            serialization.NoEncryption(),
        )

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "swarm mission CA")])
    ca = (
        x509.CertificateBuilder()
        .subject_name(ca_name)
        .issuer_name(ca_name)
        .public_key(ca_key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(start)
        .not_valid_after(end)
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                key_cert_sign=True,
                crl_sign=True,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()), False)
        .sign(ca_key, hashes.SHA256())
    )
    san: list[x509.GeneralName] = [
        x509.DNSName("localhost"),
        x509.IPAddress(ipaddress.ip_address("127.0.0.1")),
        x509.IPAddress(ipaddress.ip_address("::1")),
    ]
    for h in names:
        try:
            ip = x509.IPAddress(ipaddress.ip_address(h))
        except ValueError:
            ip = None
        entry = ip if ip is not None else x509.DNSName(h)
        if entry not in san:
            san.append(entry)
    write(CA_KEY_FILE, key_pem(ca_key), private=True)
    write(CA_FILE, ca.public_bytes(serialization.Encoding.PEM), private=False)
    for role in roles.names:
        key = ec.generate_private_key(ec.SECP256R1())
        cert = (
            x509.CertificateBuilder()
            .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, role)]))
            .issuer_name(ca.subject)
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(start)
            .not_valid_after(end)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(
                x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), False
            )
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), False)
            .add_extension(
                x509.ExtendedKeyUsage(
                    [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]
                ),
                critical=False,
            )
            .add_extension(x509.SubjectAlternativeName(san), critical=False)
            .sign(ca_key, hashes.SHA256())
        )
        write(f"{role}.key", key_pem(key), private=True)
        write(f"{role}.pem", cert.public_bytes(serialization.Encoding.PEM), private=False)
    text = json.dumps(roles.to_json(), indent=2) + "\n"
    write(ROLES_FILE, text.encode(), private=False)
    return written


def load_roles(directory: Path) -> Roles:
    """Read ``directory/roles.json``.

    Raises:
        UsageError: the file is missing or malformed (the message names the file).
    """
    path = Path(directory) / ROLES_FILE
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise UsageError(
            f"{path} does not exist; make the directory with 'swarm certs init {directory}'"
        ) from None
    except (OSError, ValueError) as exc:
        raise UsageError(f"{path}: not a roles file ({exc})") from None
    try:
        if data.get("format") != ROLES_FORMAT:
            raise ValueError(f"unknown format {data.get('format')!r}")
        agents: dict[str, tuple[int, ...]] = {}
        viewers: list[str] = []
        for name, info in data["roles"].items():
            keys.validate_chunk(name, "role name")
            kind = info["kind"]
            if kind == "agents" and _AGENTS.match(name):
                ids = info["robots"]
                if not ids or not all(isinstance(i, int) and i >= 0 for i in ids):
                    raise ValueError(f"{name}: robots must be ids >= 0")
                agents[name] = tuple(sorted(set(ids)))
            elif kind == "viewer" and _VIEWER.match(name):
                viewers.append(name)
            elif (kind, name) not in (("hub", HUB), ("sim", SIM)):
                raise ValueError(f"role {name!r} of kind {kind!r}")
        hosts = tuple(str(h) for h in data.get("hosts", []))
        _check_groups(list(agents.values()))
    except (AttributeError, KeyError, TypeError, ValueError, UsageError) as exc:
        raise UsageError(f"{path}: not a roles file ({exc})") from None
    return Roles(agents, tuple(viewers), hosts)


def role_files(directory: Path, role: str) -> TlsFiles:
    """The CA and ``role``'s certificate and key in ``directory``.

    Raises:
        UsageError: the directory has no CA or no certificate for ``role``.
        ConfigError: the key is readable by others (see :class:`transport.bus_config.TlsFiles`).
    """
    directory = Path(directory)
    ca, cert, key = directory / CA_FILE, directory / f"{role}.pem", directory / f"{role}.key"
    if not ca.is_file():
        raise UsageError(f"{directory} has no {CA_FILE}: make it with 'swarm certs init'")
    if not cert.is_file() or not key.is_file():
        raise UsageError(f"{directory} has no certificate for role {role!r} ({role}.pem/.key)")
    return TlsFiles(ca=ca, cert=cert, key=key)
