"""The container lab over TLS (docker/compose.yaml + docker/compose.tls.yaml), from the host.

Started by docker/tests/run.sh after the fault checks, with the certificates of
docker/tls/make-certs.sh in PENDULAB_TLS_DIR and the same images. It brings the TLS lab up
and checks, each wait bounded:
  - the router and both nodes come up, each node's rig linked;
  - each node's HTTPS /healthz answers a client that trusts the lab's CA, and a client
    that does not is refused in the TLS handshake;
  - a device session's telemetry reaches a zenoh client of the router, both links over
    mutual TLS (node → router, router → client);
  - the router refuses a zenoh client without a certificate, and one whose certificate
    another CA signed.
The last line is `N passed, M failed`. run.sh tears the lab down.
"""

from __future__ import annotations

import json
import os
import ssl
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
from pathlib import Path

import zenoh

sys.path.insert(0, str(Path(__file__).resolve().parent))
os.environ["PENDULAB_COMPOSE_FILES"] = ":".join(
    str(Path(__file__).resolve().parent.parent / f) for f in ("compose.yaml", "tests/compose.faults.yaml", "compose.tls.yaml")
)

import lab as L  # noqa: E402  (after the compose files are set: lab reads them at import)

CERTS = Path(os.environ["PENDULAB_TLS_DIR"])
CA = CERTS / "ca.pem"


def zenoh_tls_client(router_port: int, cert: Path | None, key: Path | None, ca: Path = CA) -> zenoh.Session:
    """A client of the router over TLS as the lab's `viewer`, showing `cert` when given."""
    conf = zenoh.Config.from_file(str(L.DOCKER_DIR / "zenoh-viewer.json5"))
    settings: list[tuple[str, object]] = [
        ("connect/endpoints", [f"tls/127.0.0.1:{router_port}"]),
        ("listen/endpoints", []),
        ("scouting/multicast/enabled", False),
        ("scouting/gossip/enabled", False),
        ("transport/link/tls/root_ca_certificate", str(ca)),
    ]
    if cert and key:
        # zenoh's TLS client shows its certificate only with enable_mtls on its own side
        # too; without it the handshake goes out bare and the router refuses it.
        settings += [
            ("transport/link/tls/connect_certificate", str(cert)),
            ("transport/link/tls/connect_private_key", str(key)),
            ("transport/link/tls/enable_mtls", True),
        ]
    for k, v in settings:
        conf.insert_json5(k, json.dumps(v))
    return zenoh.open(conf)


def other_ca(d: Path) -> tuple[Path, Path, Path]:
    """A CA the lab does not know and a client certificate it signed: (ca, cert, key)."""
    ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes"]
    run = lambda *a: subprocess.run(["openssl", *a], cwd=d, check=True, capture_output=True, timeout=30)  # noqa: E731
    run("req", "-x509", *ec, "-keyout", "ca.key", "-out", "ca.pem", "-days", "1", "-subj", "/CN=not the lab")
    run("req", *ec, "-keyout", "key.pem", "-out", "req.csr", "-subj", "/CN=mallory")
    (d / "ext").write_text("extendedKeyUsage=clientAuth\n")
    run("x509", "-req", "-in", "req.csr", "-CA", "ca.pem", "-CAkey", "ca.key", "-CAcreateserial",
        "-out", "cert.pem", "-days", "1", "-extfile", "ext")  # fmt: skip
    return d / "ca.pem", d / "cert.pem", d / "key.pem"


class TlsLab(L.Lab):
    def __init__(self) -> None:
        super().__init__()
        ctx = ssl.create_default_context(cafile=str(CA))
        for name, node in self.nodes.items():
            port = int(node.base.rsplit(":", 1)[1])
            self.nodes[name] = L.Node(name, port, tls=ctx)

    def https(self) -> str:
        out = []
        for node in self.nodes.values():
            L.require(node.healthz(), f"{node.name}: no 200 from {node.base}/healthz with the lab's CA")
            try:
                urllib.request.urlopen(f"{node.base}/healthz", timeout=5)
                raise L.CheckFailed(f"{node.name}: a client without the lab's CA got an answer")
            except urllib.error.URLError as e:
                L.require(isinstance(e.reason, ssl.SSLCertVerificationError), f"{node.name}: {e!r}")
                out.append(f"{node.name}: 200 with the CA, refused without ({e.reason.verify_message})")
        return "; ".join(out)

    def telemetry_over_tls(self) -> str:
        z = L.wait_for(
            "zenoh session with the router over mutual TLS",
            10,
            lambda: zenoh_tls_client(self.router_port, CERTS / "client" / "cert.pem", CERTS / "client" / "key.pem"),
            every=0.2,
        )
        try:
            seen = L.wait_for(
                "liveliness of both nodes at the router",
                10,
                lambda: live if (live := L.live_nodes(z)) >= set(L.NODES) else None,
            )
            tel = L.Telemetry(z)
            node = self.a()
            node.new_session(L.hold(1.0))
            t = time.monotonic()
            node.start()
            first = tel.wait_first_after(node.name, t, 10)
            node.wait_ended(30)
            with tel.lock:
                samples = tel.samples.get(node.name, 0)
            L.require(samples > 0, f"{node.name}: telemetry arrived but no samples in it")
            return (
                f"nodes {sorted(seen)} live through the router; {node.name}'s first telemetry "
                f"{first - t:.2f} s after start, {samples} samples over node → router → client TLS links"
            )
        finally:
            L.close(z)

    def refusals(self) -> str:
        out = []
        try:
            z = zenoh_tls_client(self.router_port, None, None)
            L.close(z)
            raise L.CheckFailed("the router let in a client without a certificate")
        except zenoh.ZError as e:
            out.append(f"no certificate: refused ({str(e)[:80]})")
        with tempfile.TemporaryDirectory() as d:
            ca, cert, key = other_ca(Path(d))
            for what, c, k, trust in (
                ("a certificate another CA signed", cert, key, CA),
                ("a client that does not trust the lab's CA", CERTS / "client" / "cert.pem", CERTS / "client" / "key.pem", ca),
            ):
                try:
                    z = zenoh_tls_client(self.router_port, c, k, trust)
                    L.close(z)
                    raise L.CheckFailed(f"the router let in {what}")
                except zenoh.ZError:
                    out.append(f"{what}: refused")
        return "; ".join(out)


def main() -> int:
    lab = TlsLab()
    lab.check("the TLS lab comes up (router on tls with mTLS, nodes on HTTPS)", lab.up)
    if not lab.results[-1][1]:
        for name in (
            "HTTPS with the lab's CA, refused without it",
            "telemetry through the router over mutual TLS",
            "the router refuses zenoh clients without a certificate the CA signed",
        ):
            lab.results.append((name, False, "not run: the lab did not come up"))
        return lab.report()
    lab.check("HTTPS with the lab's CA, refused without it", lab.https)
    lab.check("telemetry through the router over mutual TLS", lab.telemetry_over_tls)
    lab.check("the router refuses zenoh clients without a certificate the CA signed", lab.refusals)
    return lab.report()


if __name__ == "__main__":
    sys.exit(main())
