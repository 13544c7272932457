"""Who may say what on the mesh: one certificate per service of each vehicle, and the access-control policy.

A deployment's credentials live in one folder, made by ``flightstack credentials DIR [--vehicle N ...]``:

* ``ca.pem``: the deployment's certificate authority; every node trusts it and nothing else.
  ``ca.key`` signs new certificates: it stays on the machine that made it (a node never needs it).
* ``<identity>/``: what one identity's node needs and nothing else: ``ca.pem``, the identity's
  certificate ``<identity>.pem`` (subject CN = the identity) and private key ``<identity>.key``.
  A host or container gets that folder alone (``compose.yaml`` mounts ``DIR/<service>.<vehicle>``
  at ``/credentials``); ``--uid N`` gives it to the user a container runs as, readable by no one else.
* ``deployment.json``: the vehicles the deployment has (also in the router's folder: its policy
  names every vehicle's identities).

A service finds its files in ``DIR/<identity>/`` when given the whole deployment's folder, or in
``DIR`` itself when given its own folder (as a container is).

Every link of an authenticated mesh is Zenoh mutual TLS: both ends present a certificate signed
by the CA, so a session without one never gets a link, and each end knows the other's identity
(its certificate's common name). Links are encrypted too, which cross-host links need.

Identities: each vehicle's services, named with the vehicle (``sim.1``, ``px4_bridge.1``,
``estimator.1``, ``controller.1``, ``recorder.1``: role, a dot, the vehicle id), and the
deployment's ``operator`` (a person: ``flightstack cmd``, ``flightstack sitl``), ``observer``
(read-only tools) and ``router`` (``flightstack router``), which speak to every vehicle.

The access-control policy (Zenoh ``access_control``, subjects by ``cert_common_names``) is built
here from the key table in ``schemas.keys``. Nothing is allowed but what it names: a vehicle's
identity may use that vehicle's keys ``uav/<vehicle>/**`` alone, a deployment identity every
vehicle's; within them, a key with an owner accepts publications (or, for a query key, queryables
and replies) only from its owner, the command queryables accept queries only from the identities
in ``COMMAND_ASKERS``, a service's health and liveliness keys only from that service. A message on
a wildcard key expression (``uav/1/**``) is not one the policy can judge by owner: the services
refuse such samples and queries (services/runtime/service.py). Zenoh peers do not forward other
peers' messages in the default peer mesh, so each node sees the true author of every message on the
link it came in on, and enforces the policy on ingress (a node's policy names its own vehicle's
identities). With a Zenoh router in between, the router is the author of what it forwards: the
router carries the policy of every vehicle of the deployment (``flightstack credentials DIR
--print-acl`` prints it) and its clients none.
"""

from __future__ import annotations

import datetime
import ipaddress
import json
import os
import re
import stat
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from schemas import keys
from schemas.names import OBSERVER, OPERATOR, ROUTER, SERVICES

VEHICLE_ROLES = SERVICES  # one identity per vehicle: its certificate names the vehicle
DEPLOYMENT_ROLES = (OPERATOR, OBSERVER, ROUTER)  # one identity for every vehicle
ROLES = (*VEHICLE_ROLES, *DEPLOYMENT_ROLES)
CONTAINER_ROLES = (*SERVICES, ROUTER)  # compose.yaml's; the operator and observer are people and tools
CA_CERT = "ca.pem"
CA_KEY = "ca.key"
DEPLOYMENT = "deployment.json"
VALID_DAYS = 365
_ROLE_RE = re.compile(r"^[a-z][a-z0-9_]{0,31}$")
_SEP = "."  # role.vehicle: a vehicle id never holds a dot (schemas.keys), a role never does

# Which role owns each key (may publish on it; for a query key: may answer it), and who may
# ask each command queryable, from the key table (schemas/keys.py): one role per command key,
# so the key a command came on is who asked (the bridge logs and counts it so), and only the
# operator's key carries a dangerous command (services/px4_bridge/commands.py authorise).
OWNERS: dict[str, tuple[str, ...]] = {t.name: t.owners for t in keys.TOPICS if t is not keys.SERVICE_STATUS}
COMMAND_ASKERS: dict[str, tuple[str, ...]] = {t.name: t.readers for t in keys.TOPICS if t.kind == "query"}


class CredentialsError(ValueError):
    """A credentials folder that is missing, incomplete or unreadable, with the file named."""


def identity(role: str, vehicle: str | None = None) -> str:
    """The identity (certificate common name) of ``role``: ``controller.1`` for a vehicle's
    service, the bare role for the operator, observer and router."""
    if role not in VEHICLE_ROLES:
        return role
    if vehicle is None:
        raise CredentialsError(f"{role} is a vehicle's service: its identity names the vehicle")
    keys.vehicle_prefix(vehicle)  # raises on a vehicle id the keys cannot carry
    return f"{role}{_SEP}{vehicle}"


def role_of(name: str) -> str:
    """``controller.1`` -> ``controller``; a deployment identity is its own role."""
    return name.partition(_SEP)[0]


def vehicle_of(name: str) -> str | None:
    """``controller.1`` -> ``1``; None for a deployment identity (every vehicle)."""
    return name.partition(_SEP)[2] or None


def identities(vehicles: Iterable[str] = ("1",), roles: Iterable[str] = ROLES) -> tuple[str, ...]:
    """Every identity of a deployment of these vehicles (of these roles only, when given)."""
    roles = tuple(roles)
    for role in roles:
        if not _ROLE_RE.match(role):
            raise CredentialsError(f"role {role!r} must match {_ROLE_RE.pattern}")
    vehicles = tuple(dict.fromkeys(str(v) for v in vehicles))
    out = [identity(r, v) for v in vehicles for r in roles if r in VEHICLE_ROLES]
    return (*out, *(r for r in roles if r not in VEHICLE_ROLES))


def deployment_vehicles(folder: Path) -> tuple[str, ...]:
    """The vehicles of the deployment whose credentials (or one identity's folder) ``folder`` is."""
    path = folder / DEPLOYMENT
    if not folder.is_dir():
        raise CredentialsError(f"credentials folder {folder} does not exist: "
                               "make them with `flightstack credentials DIR`")
    try:
        vehicles = json.loads(path.read_text())["vehicles"]
    except FileNotFoundError:
        raise CredentialsError(f"{path} does not exist: these credentials name no vehicles (made before "
                               "vehicles had identities? make them again: flightstack credentials DIR "
                               "--vehicle N --overwrite)") from None
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise CredentialsError(f"{path} is not a deployment's list of vehicles: {exc}") from None
    if not isinstance(vehicles, list) or not vehicles:
        raise CredentialsError(f"{path} names no vehicles")
    for v in vehicles:
        try:
            keys.vehicle_prefix(str(v))
        except ValueError as exc:
            raise CredentialsError(f"{path}: {exc}") from None
    return tuple(str(v) for v in vehicles)


def create(folder: Path, vehicles: Iterable[str] = ("1",), roles: Iterable[str] = ROLES, overwrite: bool = False,
           owner: tuple[int, int] | None = None) -> Path:
    """A new CA and, per identity (each vehicle's services, the deployment's people and tools), a
    folder with ``ca.pem`` and the identity's certificate and key (readable by the creator only; a
    container's identity by ``owner`` = (uid, gid) only, the user the containers run as).

    Given an existing deployment, the identities of vehicles it does not have yet are added,
    signed by its CA (the router then needs a restart: its policy names every vehicle)."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    vehicles = tuple(dict.fromkeys(str(v) for v in vehicles))
    try:
        names = identities(vehicles, roles)
    except ValueError as exc:
        raise CredentialsError(str(exc)) from None
    if owner is not None and os.geteuid() != 0 and owner[0] != os.geteuid():
        raise CredentialsError(
            f"cannot give the keys to uid {owner[0]}: only root may (sudo flightstack credentials ... --uid "
            f"{owner[0]}), or run the containers as yourself: FLIGHTSTACK_UID={os.geteuid()} "
            f"FLIGHTSTACK_GID={os.getegid()} and --uid {os.geteuid()}")
    adding = (folder / CA_CERT).exists() and not overwrite
    if adding:
        names = tuple(n for n in names if not (folder / n / f"{n}.pem").exists())
        if not names:
            raise CredentialsError(f"{folder / CA_CERT} exists: these credentials are in use (--overwrite replaces "
                                   "them, every node then needs the new ones; --vehicle N adds a vehicle)")
        try:
            ca_key = serialization.load_pem_private_key((folder / CA_KEY).read_bytes(), password=None)
            ca = x509.load_pem_x509_certificate((folder / CA_CERT).read_bytes())
        except (OSError, ValueError) as exc:
            raise CredentialsError(f"cannot add to the deployment in {folder}: its CA is not usable here "
                                   f"({exc}); ca.key stays where the deployment was made") from None
        try:
            vehicles = tuple(dict.fromkeys((*deployment_vehicles(folder), *vehicles)))
        except CredentialsError:
            pass  # a deployment made before vehicles had identities: it has these from now on
    folder.mkdir(parents=True, exist_ok=True)
    os.chmod(folder, 0o700)  # a container mounts its own folder: the mount ignores this one's mode
    now = datetime.datetime.now(datetime.UTC)
    start, end = now - datetime.timedelta(minutes=5), now + datetime.timedelta(days=VALID_DAYS)

    def subject(cn: str) -> x509.Name:
        return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])

    if not adding:
        ca_key = ec.generate_private_key(ec.SECP256R1())
        ca = (x509.CertificateBuilder().subject_name(subject("flightstack CA")).issuer_name(subject("flightstack CA"))
              .public_key(ca_key.public_key()).serial_number(x509.random_serial_number())
              .not_valid_before(start).not_valid_after(end)
              .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
              .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                           content_commitment=False, key_encipherment=False, data_encipherment=False,
                                           key_agreement=False, encipher_only=False, decipher_only=False),
                             critical=True)
              .sign(ca_key, hashes.SHA256()))
        _write(folder / CA_KEY, _key_pem(ca_key), 0o600)
        _write(folder / CA_CERT, _cert_pem(ca), 0o644)
    for name in names:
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
        if owner is not None and role_of(name) in CONTAINER_ROLES:
            for path in (own, own / CA_CERT, own / f"{name}.pem", own / f"{name}.key"):
                os.chown(path, *owner)
    listing = json.dumps({"vehicles": list(vehicles)}).encode()
    _write(folder / DEPLOYMENT, listing, 0o644)
    if (folder / ROUTER).is_dir():
        _write(folder / ROUTER / DEPLOYMENT, listing, 0o644)
        if owner is not None:
            os.chown(folder / ROUTER / DEPLOYMENT, *owner)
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


def identity_for(service: str, vehicle: str) -> str:
    """The identity a process of this name runs as by default: a vehicle's service as itself on
    that vehicle (``controller.1``), the router as the router, any other tool as the operator
    (``--identity`` overrides)."""
    if service in VEHICLE_ROLES:
        return identity(service, vehicle)
    return ROUTER if service == ROUTER else OPERATOR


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


# what reads a key and what speaks on it, in Zenoh's names of messages
_READS = ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"]
_SPEAKS = ["put", "delete", "query", "declare_queryable", "reply", "liveliness_token"]


def access_control(vehicles: Iterable[str]) -> dict[str, Any]:
    """Zenoh's ``access_control`` section for a node that meets the identities of ``vehicles``
    (a service: its own vehicle; the router: every vehicle of the deployment) and the deployment's.

    Written for how Zenoh decides (zenoh/src/net/routing/interceptor/authorization.rs): a link
    matches each subject whose attributes it has (here: its certificate's name); for one subject
    a matching deny rule beats a matching allow rule, which beats the default ("deny"); the message
    passes if one of the link's subjects lets it. So each identity's subject is allowed its
    vehicle's keys (a deployment identity every vehicle's), in both flows, and denied on ingress
    every owned key there that it does not own. A name no subject lists, a certificate of our CA
    or not, gets nothing."""
    by_name = {t.name: t for t in keys.TOPICS}
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []

    def scope(vehicle: str) -> list[str]:
        """The rules of one scope ("*": every vehicle), each once, their ids returned in order."""
        tag = f"uav/{vehicle}"
        prefix = f"{keys.ROOT}/{vehicle}"
        everything = f"{keys.ROOT}/**" if vehicle == "*" else f"{prefix}/**"
        ids = []
        for kind, messages in (("read", _READS), ("speak", _SPEAKS)):
            rules.append({"id": f"{kind} {tag}", "permission": "allow", "flows": ["ingress", "egress"],
                          "messages": messages, "key_exprs": [everything]})
            ids.append(f"{kind} {tag}")
        return ids

    def deny(rule_id: str, messages: list[str], key: str) -> str:
        if not any(r["id"] == rule_id for r in rules):
            rules.append({"id": rule_id, "permission": "deny", "flows": ["ingress"], "messages": messages,
                          "key_exprs": [key]})
        return rule_id

    def denied(role: str, vehicle: str) -> list[str]:
        """The deny rules of ``role`` within one scope: every owned key it does not own."""
        prefix, tag = f"{keys.ROOT}/{vehicle}", f"uav/{vehicle}"
        ids = []
        for name, owners in OWNERS.items():
            topic = by_name[name]
            if role not in owners:
                msgs = ["declare_queryable", "reply"] if topic.kind == "query" else ["put", "delete"]
                ids.append(deny(f"publish {name} on {tag}", msgs, f"{prefix}/{topic.suffix}"))
        for name, askers in COMMAND_ASKERS.items():
            if role not in askers:
                ids.append(deny(f"ask {name} on {tag}", ["query"], f"{prefix}/{by_name[name].suffix}"))
        for service in SERVICES:  # a service's health and liveliness speak for it: only it may publish them
            if role != service:
                ids.append(deny(f"health of {service} on {tag}", ["put", "delete"], f"{prefix}/health/{service}"))
                ids.append(deny(f"liveliness of {service} on {tag}", ["liveliness_token"],
                                f"{prefix}/alive/{service}"))
        return ids

    vehicles = tuple(dict.fromkeys(str(v) for v in vehicles))
    for vehicle in vehicles:
        allowed = scope(vehicle)
        for role in VEHICLE_ROLES:
            name = identity(role, vehicle)
            subjects.append({"id": name, "cert_common_names": [name]})
            policies.append({"id": name, "rules": allowed + denied(role, vehicle), "subjects": [name]})
    allowed = scope("*")
    for role in DEPLOYMENT_ROLES:
        subjects.append({"id": role, "cert_common_names": [role]})
        policies.append({"id": role, "rules": allowed + denied(role, "*"), "subjects": [role]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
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
