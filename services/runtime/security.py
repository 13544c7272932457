"""Who may say what on the mesh: one certificate per service and the access-control policy.

A deployment's credentials live in one folder, made by ``flightstack credentials DIR``:

* ``ca.pem``: the deployment's certificate authority; every node trusts it and nothing else.
  ``ca.key`` signs new certificates: it stays on the machine that made it (a node never needs it).
* ``<identity>/``: what one identity's node needs and nothing else: ``ca.pem``, the identity's
  certificate ``<identity>.pem`` (subject CN = the identity) and private key ``<identity>.key``.
  A host or container gets that folder alone (``compose.yaml`` mounts ``DIR/<service>`` at
  ``/credentials``); ``--uid N`` gives it to the user a container runs as, readable by no one else.

A service finds its files in ``DIR/<identity>/`` when given the whole deployment's folder, or in
``DIR`` itself when given its own folder (as a container is).

Every link of an authenticated mesh is Zenoh mutual TLS: both ends present a certificate signed
by the CA, so a session without one never gets a link, and each end knows the other's identity
(its certificate's common name). Links are encrypted too, which cross-host links need.

Identities are the services (``sim``, ``px4_bridge``, ``estimator``, ``controller``,
``recorder``), ``operator`` (a person: ``flightstack cmd``, ``flightstack sitl``),
``observer`` (read-only tools) and ``router`` (``flightstack router``).

Every node carries the same access-control policy (Zenoh ``access_control``, subjects by
``cert_common_names``), built here from the key table in ``schemas.keys``: a key with an owner
accepts publications (or, for a query key, queryables and replies) only from its owner; the
command queryables accept queries only from the identities in ``COMMAND_ASKERS``; a service's
health and liveliness keys only from that service. Zenoh peers do not forward other peers'
messages in the default peer mesh, so each node sees the true author of every message on the
link it came in on, and enforces the policy on ingress. With a Zenoh router in between, the router
is the author of what it forwards: give the router the policy (``flightstack credentials DIR
--print-acl``) and its clients none.
"""

from __future__ import annotations

import datetime
import ipaddress
import os
import re
import stat
from pathlib import Path
from typing import Any

from schemas import keys
from schemas.names import OBSERVER, OPERATOR, ROUTER, SERVICES

IDENTITIES = (*SERVICES, OPERATOR, OBSERVER, ROUTER)
CONTAINER_IDENTITIES = (*SERVICES, ROUTER)  # compose.yaml's; the operator and observer are people and tools
CA_CERT = "ca.pem"
CA_KEY = "ca.key"
VALID_DAYS = 365
_NAME_RE = re.compile(r"^[a-z][a-z0-9_]{0,31}$")

# Which identity owns each key (may publish on it; for a query key: may answer it), and who may
# ask each command queryable, from the key table (schemas/keys.py): one identity per command key,
# so the key a command came on is who asked (the bridge logs and counts it so), and only the
# operator's key carries a dangerous command (services/px4_bridge/commands.py authorise).
OWNERS: dict[str, tuple[str, ...]] = {t.name: t.owners for t in keys.TOPICS if t is not keys.SERVICE_STATUS}
COMMAND_ASKERS: dict[str, tuple[str, ...]] = {t.name: t.readers for t in keys.TOPICS if t.kind == "query"}


class CredentialsError(ValueError):
    """A credentials folder that is missing, incomplete or unreadable, with the file named."""


def create(folder: Path, identities: tuple[str, ...] = IDENTITIES, overwrite: bool = False,
           owner: tuple[int, int] | None = None) -> Path:
    """A new CA and, per identity, a folder with ``ca.pem`` and the identity's certificate and key
    (readable by the creator only; a container's identity by ``owner`` = (uid, gid) only, the user
    the containers run as)."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    for name in identities:
        if not _NAME_RE.match(name):
            raise CredentialsError(f"identity {name!r} must match {_NAME_RE.pattern}")
    if (folder / CA_CERT).exists() and not overwrite:
        raise CredentialsError(f"{folder / CA_CERT} exists: these credentials are in use "
                               "(--overwrite replaces them; every node then needs the new ones)")
    if owner is not None and os.geteuid() != 0 and owner[0] != os.geteuid():
        raise CredentialsError(
            f"cannot give the keys to uid {owner[0]}: only root may (sudo flightstack credentials ... --uid "
            f"{owner[0]}), or run the containers as yourself: FLIGHTSTACK_UID={os.geteuid()} "
            f"FLIGHTSTACK_GID={os.getegid()} and --uid {os.geteuid()}")
    folder.mkdir(parents=True, exist_ok=True)
    os.chmod(folder, 0o700)  # a container mounts its own folder: the mount ignores this one's mode
    now = datetime.datetime.now(datetime.UTC)
    start, end = now - datetime.timedelta(minutes=5), now + datetime.timedelta(days=VALID_DAYS)

    def subject(cn: str) -> x509.Name:
        return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca = (x509.CertificateBuilder().subject_name(subject("flightstack CA")).issuer_name(subject("flightstack CA"))
          .public_key(ca_key.public_key()).serial_number(x509.random_serial_number())
          .not_valid_before(start).not_valid_after(end)
          .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
          .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                       content_commitment=False, key_encipherment=False, data_encipherment=False,
                                       key_agreement=False, encipher_only=False, decipher_only=False), critical=True)
          .sign(ca_key, hashes.SHA256()))
    _write(folder / CA_KEY, _key_pem(ca_key), 0o600)
    _write(folder / CA_CERT, _cert_pem(ca), 0o644)
    for name in identities:
        key = ec.generate_private_key(ec.SECP256R1())
        # both ends of a mesh link present one: server and client use
        cert = (x509.CertificateBuilder().subject_name(subject(name)).issuer_name(ca.subject)
                .public_key(key.public_key()).serial_number(x509.random_serial_number())
                .not_valid_before(start).not_valid_after(end)
                .add_extension(x509.SubjectAlternativeName([
                    x509.DNSName(name), x509.DNSName("localhost"), x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]),
                    critical=False)
                .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                      ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
                .sign(ca_key, hashes.SHA256()))
        own = folder / name
        own.mkdir(exist_ok=True)
        os.chmod(own, 0o700)
        _write(own / CA_CERT, _cert_pem(ca), 0o644)
        _write(own / f"{name}.pem", _cert_pem(cert), 0o644)
        _write(own / f"{name}.key", _key_pem(key), 0o600)
        if owner is not None and name in CONTAINER_IDENTITIES:
            for path in (own, own / CA_CERT, own / f"{name}.pem", own / f"{name}.key"):
                os.chown(path, *owner)
    return folder


def _key_pem(key: Any) -> bytes:
    from cryptography.hazmat.primitives import serialization

    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


def _cert_pem(cert: Any) -> bytes:
    from cryptography.hazmat.primitives import serialization

    return cert.public_bytes(serialization.Encoding.PEM)


def _write(path: Path, data: bytes, mode: int) -> None:
    # a private key is never, even for a moment, readable by others
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, mode)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.chmod(path, mode)


def _who(path: Path) -> str:
    try:
        st = path.stat()
    except OSError:
        return ""
    return f" (owner uid {st.st_uid}, mode {stat.S_IMODE(st.st_mode):04o}; this process runs as uid {os.geteuid()})"


def _readable(path: Path, what: str) -> None:
    """Raise CredentialsError, naming the file and the fix, unless ``path`` is a readable PEM file."""
    try:
        with open(path, "rb") as f:
            head = f.read(64)
    except FileNotFoundError:
        raise CredentialsError(f"{path} does not exist ({what})") from None
    except IsADirectoryError:
        raise CredentialsError(f"{path} is a folder, not {what} (a mount of a file that did not exist?)") from None
    except PermissionError:
        raise CredentialsError(
            f"{path} is not readable by this user{_who(path)}: make the credentials for it "
            "(flightstack credentials DIR --uid <its uid>)") from None
    except OSError as exc:
        raise CredentialsError(f"{path} cannot be read ({what}): {exc}") from None
    if not head.startswith(b"-----BEGIN "):
        raise CredentialsError(f"{path} is not a PEM file ({what})")


def identity_files(folder: Path, identity: str) -> tuple[Path, Path, Path]:
    """(CA certificate, the identity's certificate, its key), each checked to be readable: from
    ``folder/<identity>/`` (a whole deployment's folder) or ``folder`` (the identity's own)."""
    try:
        return _identity_files(folder, identity)
    except PermissionError as exc:  # a folder on the way that this user may not enter
        where = folder if not os.access(folder, os.X_OK) or not exc.filename else Path(exc.filename).parent
        raise CredentialsError(f"credentials folder {where} is not readable by this user{_who(where)}: "
                               "make the credentials for it (flightstack credentials DIR --uid <its uid>)") from None


def _identity_files(folder: Path, identity: str) -> tuple[Path, Path, Path]:
    make = "make them with `flightstack credentials DIR`"
    if not folder.is_dir():
        raise CredentialsError(f"credentials folder {folder} does not exist: {make}")
    if (folder / identity / f"{identity}.pem").exists():
        folder = folder / identity
    ca, cert, key = folder / CA_CERT, folder / f"{identity}.pem", folder / f"{identity}.key"
    if not ca.exists():
        raise CredentialsError(f"{folder} holds no {CA_CERT}: {make}")
    if not cert.exists():
        have = sorted({p.stem for p in folder.glob("*.pem") if p.name != CA_CERT}
                      | {p.parent.name for p in folder.glob(f"*/{CA_CERT}")})
        raise CredentialsError(f"no certificate for identity {identity!r} in {folder} (it has: {', '.join(have)})")
    _readable(ca, "the deployment's CA certificate")
    _readable(cert, f"{identity}'s certificate")
    _readable(key, f"{identity}'s private key")
    return ca.resolve(), cert.resolve(), key.resolve()


def identity_for(service: str) -> str:
    """The identity a process of this name runs as by default: a stack service as itself, any
    other tool as the operator (``--identity`` overrides)."""
    return service if service in (*SERVICES, ROUTER) else OPERATOR


def zenoh_tls(folder: Path, identity: str) -> dict[str, Any]:
    """The ``transport.link.tls`` part of a node's Zenoh config: mutual TLS with our CA. Names
    are not checked against addresses (a mesh runs on loopback or on addresses chosen at
    deployment); the identity is the certificate's CN, which the access control checks."""
    ca, cert, key = identity_files(folder, identity)
    return {"root_ca_certificate": str(ca), "enable_mtls": True, "verify_name_on_connect": False,
            "listen_certificate": str(cert), "listen_private_key": str(key),
            "connect_certificate": str(cert), "connect_private_key": str(key)}


def tls_endpoints(endpoints: list[str]) -> list[str]:
    """An authenticated mesh has no plain links: tcp/ endpoints become tls/ (same address)."""
    return ["tls/" + e[4:] if e.startswith("tcp/") else e for e in endpoints]


def _deny(rule_id: str, messages: list[str], key: str) -> dict[str, Any]:
    return {"id": rule_id, "permission": "deny", "flows": ["ingress"], "messages": messages, "key_exprs": [key]}


def access_control(vehicle_pattern: str = "*") -> dict[str, Any]:
    """Zenoh's ``access_control`` section, written for how Zenoh decides: a link matches every
    subject whose attributes it has (here "everyone" and its certificate's name); the message is
    allowed as soon as one of those subjects has no deny rule matching it (with the default
    "allow"). So each identity's subject carries a deny for every owned key it does not own, and
    "everyone" (a certificate of our CA with any other name) carries them all. Keys without an
    owner are open to authenticated sessions; others never get a link."""
    prefix = f"{keys.ROOT}/{vehicle_pattern}"
    by_name = {t.name: t for t in keys.TOPICS}
    rules: list[dict[str, Any]] = []
    allowed: dict[str, tuple[str, ...]] = {}  # rule id -> the identities it does not apply to
    for name, owners in OWNERS.items():
        topic = by_name[name]
        msgs = ["declare_queryable", "reply"] if topic.kind == "query" else ["put", "delete"]
        rules.append(_deny(f"publish {name}", msgs, f"{prefix}/{topic.suffix}"))
        allowed[f"publish {name}"] = owners
    for name, askers in COMMAND_ASKERS.items():
        rules.append(_deny(f"ask {name}", ["query"], f"{prefix}/{by_name[name].suffix}"))
        allowed[f"ask {name}"] = askers
    # a service's health and liveliness speak for it: only it may publish them
    for name in SERVICES:
        rules.append(_deny(f"health of {name}", ["put", "delete"], f"{prefix}/health/{name}"))
        rules.append(_deny(f"liveliness of {name}", ["liveliness_token"], f"{prefix}/alive/{name}"))
        allowed[f"health of {name}"] = allowed[f"liveliness of {name}"] = (name,)
    subjects = [{"id": "everyone"}] + [{"id": name, "cert_common_names": [name]} for name in IDENTITIES]
    policies = [{"rules": [r["id"] for r in rules], "subjects": ["everyone"]}]
    for name in IDENTITIES:
        denied = [r["id"] for r in rules if name not in allowed[r["id"]]]
        if denied:
            policies.append({"rules": denied, "subjects": [name]})
    return {"enabled": True, "default_permission": "allow", "rules": rules, "subjects": subjects,
            "policies": policies}



def tls_refusal(endpoint: str, tls: dict[str, Any], timeout_s: float = 2.0) -> str:
    """Why a ``tls/host:port`` endpoint refuses this node's credentials ("" when it accepts them, or
    when nothing answers there yet): a router of another deployment presents a certificate our CA
    did not sign, or refuses ours. Zenoh says only "unable to connect" for both and for a router
    not up yet, so a client would wait for ever; this handshake tells them apart."""
    import socket
    import ssl

    proto, _, address = endpoint.partition("/")
    host, _, port = address.rpartition(":")
    if proto != "tls" or not port.isdigit():
        return ""
    host = host.strip("[]")
    ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
    ctx.check_hostname = False  # as Zenoh's verify_name_on_connect: false; the CA is what counts
    try:
        ctx.load_verify_locations(tls["root_ca_certificate"])
        ctx.load_cert_chain(tls["connect_certificate"], tls["connect_private_key"])
    except (OSError, ssl.SSLError, KeyError):
        return ""
    try:
        sock = socket.create_connection((host, int(port)), timeout=timeout_s)
    except OSError:
        return ""  # nothing listens there (yet)
    try:
        with ctx.wrap_socket(sock) as link:
            link.settimeout(0.5)
            link.recv(1)  # TLS 1.3: a server refuses the client's certificate after the handshake
    except ssl.SSLCertVerificationError as exc:
        return (f"the router at {endpoint} presents a certificate our CA did not sign ({exc.verify_message}): "
                "it belongs to another deployment")
    except ssl.SSLError as exc:
        if "alert" in str(exc).lower():  # what rustls answers a certificate it did not sign with
            return f"the router at {endpoint} refuses our certificate ({exc.reason}): it belongs to another deployment"
        return ""
    except OSError:
        return ""  # a timeout: the router waits for Zenoh's handshake, so it accepted us
    finally:
        sock.close()
    return ""
