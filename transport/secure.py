"""A secured fleet link: TLS with client certificates, and Zenoh access control by role.

Topology: one Zenoh router, every other node a client connecting to it over ``tls/``, each with
its own certificate (mutual TLS). The router's ``access_control`` (Zenoh's own ACL, checked
on the router for every message in and out of each client) names each client by its
certificate's common name and allows by default nothing:

- the mission service (CN ``mission-service`` unless told otherwise) may do anything under
  ``patrol/**``: publish orders, instant actions and trajectories, answer mission requests,
  follow states, connections and liveliness;
- robot ``R`` may publish only ``.../R/state`` and ``.../R/connection``, declare its liveliness
  token ``patrol/alive/*/R``, and subscribe to (and fetch the cached last sample of) only its
  own ``order``, ``instantActions`` and ``trajectory``;
- an operator (CN ``operator``) may only send mission requests, blockage requests (fence off,
  clear, list), control requests (cancel, pause, resume) and alarm answers, and read the site's
  status and history and its service's liveliness (``patrol fleet``, ``patrol missions --connect``);
- the MQTT bridge (CN ``mqtt-bridge``) may do for the site's robots what each robot may do for
  itself: publish their reports, hold their liveliness, hear their orders;
- anyone else, even with a certificate from the same CA, gets nothing through.

``mosquitto_config`` gives the same for VDA 5050 over MQTT, as deployments of it do: a
Mosquitto broker with TLS and client certificates, each client's user name its certificate's
common name (``use_identity_as_username``), and an ACL that lets vehicle R of manufacturer M
write only ``uagv/v2/M/R/state|connection|factsheet|visualization`` and read only its own
``order``, ``instantActions`` and ``trajectory``, and the bridge read every vehicle's reports
and write their orders. A vehicle's certificate cannot speak as another vehicle.

``router_config`` and ``client_config`` give the json5 documents; ``make_certs`` writes a
throw-away CA and certificates (for tests and trials: use your own PKI on a site).
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import json
from collections.abc import Sequence
from pathlib import Path

from transport.errors import TransportError
from transport.keys import (
    EVERYTHING,
    alarms_pattern,
    alive_pattern,
    blockages_pattern,
    claims_pattern,
    console_key,
    control_pattern,
    fleet_key,
    history_key,
    missions_pattern,
    robot_pattern,
    schedule_pattern,
)

SERVICE_CN = "mission-service"
OPERATOR_CN = "operator"
BRIDGE_CN = "mqtt-bridge"  # the MQTT bridge, on both sides: its Zenoh role and its broker user
BROKER_CN = "mqtt-broker"  # the Mosquitto broker's server certificate
_ADV = "@adv/**"  # zenoh-ext's advanced pub/sub: cache queries and detection tokens below a key
_ALL = ["put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
        "liveliness_token", "declare_liveliness_subscriber", "liveliness_query"]


def _robot_keys(robot: str, topics: Sequence[str]) -> list[str]:
    keys = []
    for t in topics:
        keys += [robot_pattern(robot, t), f"{robot_pattern(robot, t)}/{_ADV}"]
    return keys


def access_control(robots: Sequence[str], service_cn: str = SERVICE_CN, operator_cn: str = OPERATOR_CN) -> dict:
    """The router's ``access_control`` section for these robot ids (see the module docstring)."""
    rules = [
        {"id": "service", "permission": "allow", "flows": ["ingress", "egress"], "messages": _ALL,
         "key_exprs": [EVERYTHING, f"{EVERYTHING}/{_ADV}"]},
        {"id": "operator", "permission": "allow", "flows": ["ingress", "egress"], "messages": ["query", "reply"],
         "key_exprs": [missions_pattern(), blockages_pattern(), control_pattern(), alarms_pattern(), schedule_pattern(), fleet_key("*"),
                       history_key("*"), console_key("*")]},
        {"id": "operator sees the service", "permission": "allow", "flows": ["ingress", "egress"],
         "messages": ["liveliness_query", "reply", "declare_liveliness_subscriber", "liveliness_token"],
         "key_exprs": [claims_pattern(), f"**/{claims_pattern()}"]},
        {"id": "operator hears alarms", "permission": "allow", "flows": ["ingress", "egress"], "messages": ["declare_subscriber", "put"],
         "key_exprs": [alarms_pattern()]},
    ]
    subjects = [{"id": "service", "cert_common_names": [service_cn]}, {"id": "operator", "cert_common_names": [operator_cn]}]
    policies = [{"id": "service", "rules": ["service"], "subjects": ["service"]},
                {"id": "operator", "rules": ["operator", "operator hears alarms", "operator sees the service"], "subjects": ["operator"]}]
    if robots:
        rules += [
            {"id": "bridge reports", "permission": "allow", "flows": ["ingress"], "messages": ["put", "liveliness_token"],
             "key_exprs": [k for r in robots for k in _robot_keys(r, ["state", "connection", "factsheet", "visualization"])]
             + [alive_pattern(r) for r in robots]},
            {"id": "bridge listens", "permission": "allow", "flows": ["ingress", "egress"],
             "messages": ["declare_subscriber", "query", "reply", "liveliness_token", "declare_liveliness_subscriber", "liveliness_query",
                          "put", "declare_queryable"],
             "key_exprs": [k for r in robots for k in _robot_keys(r, ["order", "instantActions", "trajectory", "state", "connection",
                                                                          "factsheet", "visualization"])]},
        ]
        states = [k for r in robots for k in _robot_keys(r, ["state", "visualization"])]  # (the console's map: heard, never sent)
        rules += [{"id": "operator subscribes to the robots", "permission": "allow", "flows": ["ingress"], "messages": ["declare_subscriber"],
                   "key_exprs": states},
                  {"id": "operator hears the robots", "permission": "allow", "flows": ["egress"], "messages": ["put"], "key_exprs": states}]
        policies[1]["rules"] += ["operator subscribes to the robots", "operator hears the robots"]
        subjects.append({"id": "bridge", "cert_common_names": [BRIDGE_CN]})
        policies.append({"id": "bridge", "rules": ["bridge reports", "bridge listens"], "subjects": ["bridge"]})
    for r in robots:
        rules += [
            {"id": f"{r} reports", "permission": "allow", "flows": ["ingress"], "messages": ["put"],
             "key_exprs": _robot_keys(r, ["state", "connection", "factsheet", "visualization"])},
            {"id": f"{r} is heard", "permission": "allow", "flows": ["egress"], "messages": ["declare_subscriber"],
             "key_exprs": _robot_keys(r, ["state", "connection", "factsheet", "visualization"])},  # (a publisher sends only when it knows of a subscriber)
            {"id": f"{r} is alive", "permission": "allow", "flows": ["ingress"], "messages": ["liveliness_token"],
             "key_exprs": [alive_pattern(r)]},
            {"id": f"{r} listens", "permission": "allow", "flows": ["ingress", "egress"],
             "messages": ["declare_subscriber", "query", "reply", "liveliness_token", "declare_liveliness_subscriber", "liveliness_query"],
             "key_exprs": _robot_keys(r, ["order", "instantActions", "trajectory"])},
            {"id": f"{r} is commanded", "permission": "allow", "flows": ["egress"], "messages": ["put"],
             "key_exprs": _robot_keys(r, ["order", "instantActions", "trajectory"])},
            {"id": f"{r} own cache", "permission": "allow", "flows": ["ingress", "egress"],
             "messages": ["declare_queryable", "query", "reply", "liveliness_token", "declare_liveliness_subscriber", "liveliness_query"],
             "key_exprs": [f"{robot_pattern(r, 'state')}/{_ADV}", f"{robot_pattern(r, 'connection')}/{_ADV}"]},
        ]
        subjects.append({"id": f"robot {r}", "cert_common_names": [r]})
        policies.append({"id": f"robot {r}", "rules": [f"{r} reports", f"{r} is heard", f"{r} is alive", f"{r} listens", f"{r} is commanded", f"{r} own cache"],
                         "subjects": [f"robot {r}"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


def _tls(certs_dir, name: str, side: str) -> dict:
    d = Path(certs_dir)
    tls = {"root_ca_certificate": str(d / "ca.pem"), "enable_mtls": True, "verify_name_on_connect": True}
    if side == "listen":
        tls.update(listen_certificate=str(d / f"{name}.pem"), listen_private_key=str(d / f"{name}.key"))
    else:
        tls.update(connect_certificate=str(d / f"{name}.pem"), connect_private_key=str(d / f"{name}.key"))
    return tls


def router_config(listen: str, certs_dir, robots: Sequence[str], name: str = "router", service_cn: str = SERVICE_CN) -> dict:
    """The secured router: listens on ``listen`` (a ``tls/`` endpoint) with its certificate,
    requires client certificates from the CA, and enforces ``access_control(robots)``."""
    return {**_secured("router", "listen", listen, certs_dir, name), "access_control": access_control(robots, service_cn)}


def client_config(connect: str, certs_dir, name: str) -> dict:
    """A client (service, robot or operator) connecting to the secured router as ``name``."""
    return _secured("client", "connect", connect, certs_dir, name)


def _secured(mode: str, side: str, endpoint: str, certs_dir, name: str) -> dict:
    """A zenoh config of ``mode`` that listens or connects (``side``) on one tls/ endpoint as
    ``name``, with scouting off."""
    if not endpoint.startswith("tls/"):
        verb = "listens on" if side == "listen" else "connects to"
        raise TransportError(f"a secured {mode} {verb} a tls/ endpoint, got {endpoint!r}")
    return {
        "mode": mode,
        side: {"endpoints": [endpoint]},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"link": {"protocols": ["tls"], "tls": _tls(certs_dir, name, side)}},
    }


VEHICLE_WRITES = ("state", "connection", "factsheet", "visualization")
VEHICLE_READS = ("order", "instantActions", "trajectory")


def mosquitto_config(port: int, certs_dir, acl_path, host: str = "127.0.0.1") -> str:
    """The broker's mosquitto.conf: one TLS listener on ``host:port`` that wants a client
    certificate from the CA and takes its common name as the user name, and the ACL file."""
    d = Path(certs_dir)
    return "\n".join([
        "# patrol secure-config: VDA 5050 over MQTT with client certificates (mosquitto -c this file)",
        "per_listener_settings false",
        "allow_anonymous false",
        "persistence false",
        f"acl_file {acl_path}",
        f"listener {port} {host}",
        f"cafile {d / 'ca.pem'}",
        f"certfile {d / (BROKER_CN + '.pem')}",
        f"keyfile {d / (BROKER_CN + '.key')}",
        "require_certificate true",
        "use_identity_as_username true",
        "",
    ])


def mosquitto_acl(vehicles: Sequence[tuple[str, str]], bridge_cn: str = BRIDGE_CN) -> str:
    """The broker's ACL for ``vehicles`` ((manufacturer, serial) pairs): see the module docstring."""
    lines = ["# patrol secure-config: who may read and write which VDA 5050 topic (user = certificate common name)", "",
             f"user {bridge_cn}"]
    lines += [f"topic read uagv/v2/+/+/{t}" for t in VEHICLE_WRITES] + [f"topic write uagv/v2/+/+/{t}" for t in VEHICLE_READS]
    for manufacturer, serial in vehicles:
        lines += ["", f"user {serial}"]
        lines += [f"topic write uagv/v2/{manufacturer}/{serial}/{t}" for t in VEHICLE_WRITES]
        lines += [f"topic read uagv/v2/{manufacturer}/{serial}/{t}" for t in VEHICLE_READS]
    return "\n".join(lines) + "\n"


def mqtt_tls(certs_dir, name: str) -> tuple[Path, Path, Path]:
    """(CA, certificate, key) of ``name`` in ``certs_dir``, for an MQTT client with a certificate."""
    d = Path(certs_dir)
    files = (d / "ca.pem", d / f"{name}.pem", d / f"{name}.key")
    missing = [str(f) for f in files if not f.is_file()]
    if missing:
        raise TransportError(f"MQTT TLS: {', '.join(missing)} not found (patrol secure-config --make-certs writes them)")
    return files


def write_config(doc: dict, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    return path


def make_certs(out_dir, names: Sequence[str], days: int = 2) -> Path:
    """A throw-away CA (``ca.pem``, ``ca.key``) and for each name a key and a certificate signed
    by it, with the name as common name and localhost / 127.0.0.1 as alternative names."""
    try:
        from cryptography import x509
        from cryptography.hazmat.primitives import hashes, serialization
        from cryptography.hazmat.primitives.asymmetric import ec
        from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID
    except ImportError:
        raise TransportError("making certificates needs the 'cryptography' package: pip install 'substation-patrol[secure]'") from None
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    now = dt.datetime.now(dt.timezone.utc)

    def pem_key(key):
        return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption())

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "patrol throw-away CA")])
    ca = (x509.CertificateBuilder().subject_name(ca_name).issuer_name(ca_name).public_key(ca_key.public_key())
          .serial_number(x509.random_serial_number()).not_valid_before(now - dt.timedelta(minutes=5))
          .not_valid_after(now + dt.timedelta(days=days))
          .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
          .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True, content_commitment=False,
                                       key_encipherment=False, data_encipherment=False, key_agreement=False,
                                       encipher_only=False, decipher_only=False), critical=True)
          .sign(ca_key, hashes.SHA256()))
    (out / "ca.pem").write_bytes(ca.public_bytes(serialization.Encoding.PEM))
    (out / "ca.key").write_bytes(pem_key(ca_key))  # to sign more later; keep it off the robots
    (out / "ca.key").chmod(0o600)
    for name in names:
        key = ec.generate_private_key(ec.SECP256R1())
        cert = (x509.CertificateBuilder().subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name)]))
                .issuer_name(ca_name).public_key(key.public_key()).serial_number(x509.random_serial_number())
                .not_valid_before(now - dt.timedelta(minutes=5)).not_valid_after(now + dt.timedelta(days=days))
                .add_extension(x509.SubjectAlternativeName([x509.DNSName("localhost"), x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]),
                               critical=False)
                .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
                .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                .sign(ca_key, hashes.SHA256()))
        (out / f"{name}.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
        key_path = out / f"{name}.key"
        key_path.write_bytes(pem_key(key))
        key_path.chmod(0o600)
    return out


def make_signing_key(folder) -> tuple[Path, Path]:
    """An Ed25519 key pair for signing mission records: ``records-signing.key`` (PEM, private,
    mode 0600) and ``records-signing.pub`` (PEM, public) in ``folder``."""
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey
    from cryptography.hazmat.primitives.serialization import Encoding, NoEncryption, PrivateFormat, PublicFormat

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    key = Ed25519PrivateKey.generate()
    private, public = folder / "records-signing.key", folder / "records-signing.pub"
    private.write_bytes(key.private_bytes(Encoding.PEM, PrivateFormat.PKCS8, NoEncryption()))
    private.chmod(0o600)
    public.write_bytes(key.public_key().public_bytes(Encoding.PEM, PublicFormat.SubjectPublicKeyInfo))
    return private, public


# --- a mesh of sites (docs/deployment.md) -------------------------------------------------------
CONTROL_CN = "control-room"  # the control room's router
VIEWER_CN = "control-viewer"  # a control-room client that may read every site
CONTROLLER_CN = "control-operator"  # ... and may also control them (requests, control, blockages, alarm answers)
SITE_ROLES = ("router", SERVICE_CN, OPERATOR_CN, BRIDGE_CN)  # each site's own certificates, besides its robots'


def mesh_cn(name: str, site: str) -> str:
    """The common name of a site's certificate on a mesh: ``dog-1@site-a``, ``router@site-a``
    (robot ids repeat across sites; their certificates never do)."""
    return f"{name}@{site}"


def _scoped(acl: dict, namespace: str, names: dict) -> dict:
    """``acl`` for processes under ``namespace``: every key under it, common names renamed."""
    rules = [{**r, "key_exprs": [f"{namespace}/{k}" for k in r["key_exprs"]]} for r in acl["rules"]]
    subjects = [{**s, "cert_common_names": [names.get(cn, cn) for cn in s["cert_common_names"]]} for s in acl["subjects"]]
    return {**acl, "rules": rules, "subjects": subjects}


def site_access_control(site: str, robots: Sequence[str]) -> dict:
    """A site router's ``access_control`` on a mesh: the site's own roles as ``access_control``
    gives them, under the site's namespace and with the site's certificates, and the control
    room's router allowed the site's own keys (``site/patrol/site/**``: its status, history,
    liveliness, requests, alarms), never its robots' traffic."""
    names = {SERVICE_CN: mesh_cn(SERVICE_CN, site), OPERATOR_CN: mesh_cn(OPERATOR_CN, site), BRIDGE_CN: mesh_cn(BRIDGE_CN, site),
             **{r: mesh_cn(r, site) for r in robots}}
    acl = _scoped(access_control(robots), site, names)
    acl["rules"].append({"id": "control room", "permission": "allow", "flows": ["ingress", "egress"], "messages": _ALL,
                         "key_exprs": [f"{site}/patrol/{site}/**"]})
    acl["subjects"].append({"id": "control room", "cert_common_names": [CONTROL_CN]})
    acl["policies"].append({"id": "control room", "rules": ["control room"], "subjects": ["control room"]})
    return acl


def control_access_control(sites: Sequence[str]) -> dict:
    """The control room router's ``access_control``: each site's router may carry only its
    own site's keys (so nothing of site A reaches site B); a viewer may read every site's status,
    history, liveliness and alarms; a controller may also send requests, control and answers."""
    reads = {"query": [fleet_key("*"), history_key("*"), console_key("*")], "live": [claims_pattern()], "hear": [alarms_pattern()]}
    controls = [missions_pattern(), blockages_pattern(), control_pattern(), alarms_pattern(), schedule_pattern()]
    rules, subjects, policies = [], [], []
    for site in sites:
        rules.append({"id": f"site {site}", "permission": "allow", "flows": ["ingress", "egress"], "messages": _ALL, "key_exprs": [f"{site}/**"]})
        subjects.append({"id": f"site {site}", "cert_common_names": [mesh_cn("router", site)]})
        policies.append({"id": f"site {site}", "rules": [f"site {site}"], "subjects": [f"site {site}"]})
    rules += [
        {"id": "read", "permission": "allow", "flows": ["ingress", "egress"], "messages": ["query", "reply"],
         "key_exprs": [f"*/{k}" for k in reads["query"]]},
        {"id": "liveliness", "permission": "allow", "flows": ["ingress", "egress"],
         "messages": ["liveliness_query", "reply", "declare_liveliness_subscriber", "liveliness_token"],
         "key_exprs": [f"**/{k}" for k in reads["live"]]},
        {"id": "hear", "permission": "allow", "flows": ["ingress", "egress"], "messages": ["declare_subscriber", "put"],
         "key_exprs": [f"*/{k}" for k in reads["hear"]]},
        {"id": "control", "permission": "allow", "flows": ["ingress", "egress"], "messages": ["query", "reply"],
         "key_exprs": [f"*/{k}" for k in controls]},
    ]
    subjects += [{"id": "viewer", "cert_common_names": [VIEWER_CN]}, {"id": "controller", "cert_common_names": [CONTROLLER_CN]}]
    policies += [{"id": "viewer", "rules": ["read", "liveliness", "hear"], "subjects": ["viewer"]},
                 {"id": "controller", "rules": ["read", "liveliness", "hear", "control"], "subjects": ["controller"]}]
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


def control_router_config(listen: str, certs_dir, sites: Sequence[str]) -> dict:
    """The control room's router: listens on ``listen`` (tls/) as ``control-room``, the site
    routers and the control room's clients connect to it."""
    return {**_secured("router", "listen", listen, certs_dir, CONTROL_CN), "access_control": control_access_control(sites)}


def site_router_config(listen: str, control: str, certs_dir, site: str, robots: Sequence[str]) -> dict:
    """A site's router: listens on ``listen`` (tls/, the site's network) for the site's
    processes and connects to the control room's router at ``control`` (tls/), with one
    certificate (``router@site``) both ways."""
    if not control.startswith("tls/"):
        raise TransportError(f"a site router connects to the control room over a tls/ endpoint, got {control!r}")
    doc = _secured("router", "listen", listen, certs_dir, mesh_cn("router", site))
    doc["connect"] = {"endpoints": [control]}
    tls = doc["transport"]["link"]["tls"]
    tls.update(connect_certificate=tls["listen_certificate"], connect_private_key=tls["listen_private_key"])
    return {**doc, "access_control": site_access_control(site, robots)}


def site_client_config(connect: str, certs_dir, name: str, site: str) -> dict:
    """A process of ``site`` (its service, a robot, its operator, its bridge: ``name``) on the
    mesh: the site's namespace, its own certificate ``name@site``."""
    return {**client_config(connect, certs_dir, mesh_cn(name, site)), "namespace": site}
