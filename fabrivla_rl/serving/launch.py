"""Build a :class:`~fabrivla_rl.serving.server.PolicyServer` from the CLI's names (policy, artifacts)."""

from __future__ import annotations

import ipaddress

from fabrivla_rl.errors import ConfigurationError


def build_server(
    policy: str,
    *,
    jcac: str | None = None,
    risk_jcac: str | None = None,
    monitor: str | None = None,
    max_side: int = 1024,
):
    """The policy (``--policy``) with its JCAC set, the comparable risk's references and a context monitor."""
    from fabrivla_rl.policies.context_shift import ContextShiftMonitor
    from fabrivla_rl.policies.jcac import Calibration
    from fabrivla_rl.policies.loading import jcac_digest, jcac_head_dir, load_collection_policy
    from fabrivla_rl.serving.server import PolicyServer

    if max_side < 1:
        raise ConfigurationError(f"--max-side must be at least 1, got {max_side}")
    if risk_jcac and not jcac:
        raise ConfigurationError("--risk-calibration ranks JCAC's radii: give the boxes' calibration with --jcac")
    loaded = load_collection_policy(policy, jcac=jcac)
    calibration = Calibration.load(jcac) if jcac else None
    risk = Calibration.load(risk_jcac) if risk_jcac else None
    if risk is not None:
        risk.check_policy(loaded.fingerprint, risk_jcac)
    return PolicyServer(
        loaded,
        calibration=calibration,
        risk_calibration=risk,
        monitor=ContextShiftMonitor.load(monitor) if monitor else None,
        calibration_fingerprint=jcac_digest(jcac, jcac_head_dir(jcac, calibration)) if jcac else None,
        max_side=max_side,
    )


def check_bind(host: str, port: int, public: bool) -> None:
    """Loopback unless ``--public``: a policy server has no authentication."""
    if not 0 <= port <= 65535:
        raise ConfigurationError(f"--port must be in 0..65535, got {port}")
    try:
        loopback = ipaddress.ip_address(host).is_loopback
    except ValueError:
        loopback = host == "localhost"
    if not loopback and not public:
        raise ConfigurationError(f"--host {host} is not a loopback address; add --public to serve other machines")
