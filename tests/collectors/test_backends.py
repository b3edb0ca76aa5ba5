"""The collector backend table, policy placement, and the local Ray instance's network exposure."""

import ipaddress
import os

import pytest
from tensordict.nn import TensorDictModuleBase

from fabrivla_rl.collectors import CollectConfig
from fabrivla_rl.collectors.backends import BACKENDS, PolicySource, choose_backend, start_ray, stop_ray
from fabrivla_rl.errors import ConfigurationError


class _Unpicklable(TensorDictModuleBase):
    in_keys, out_keys = [], []

    def __init__(self):
        super().__init__()
        self.hook = lambda td: td  # a local function: pickle refuses it

    def forward(self, td):
        return td


def test_the_backend_comes_from_the_config_alone():
    assert choose_backend(CollectConfig(workers=1)) == "single"
    assert choose_backend(CollectConfig(workers=1, layout="per-env")) == "single"
    assert choose_backend(CollectConfig(workers=2)) == "batched"
    assert choose_backend(CollectConfig(workers=2, layout="per-env")) == "per-env"
    assert choose_backend(CollectConfig(workers=3, backend="ray")) == "ray"
    assert choose_backend(CollectConfig(workers=1, layout="vectorized")) == "vectorized"  # a batched simulator
    assert set(BACKENDS) == {"single", "batched", "per-env", "ray", "isolated", "vectorized"}


def test_worker_backends_get_a_factory_or_a_module_that_pickles():
    module = _Unpicklable()
    with pytest.raises(ConfigurationError, match="cannot be pickled into worker processes"):
        PolicySource(module).remote()
    assert "policy_factory" in PolicySource(module, _Unpicklable).remote()
    assert PolicySource(None, _Unpicklable).local().policy is not None  # built here from the factory
    assert PolicySource(module, _Unpicklable).local().policy is module  # the module is used where it lives
    with pytest.raises(ConfigurationError, match="give a policy"):
        PolicySource(None, None)


def _listening_addresses() -> dict[str, set[str]]:
    import psutil

    found: dict[str, set[str]] = {}
    for proc in psutil.Process(os.getpid()).children(recursive=True):
        try:
            for conn in proc.net_connections(kind="inet"):
                if conn.status == psutil.CONN_LISTEN:
                    found.setdefault(proc.name(), set()).add(conn.laddr.ip)
        except (psutil.NoSuchProcess, psutil.AccessDenied):
            continue
    return found


def _is_loopback(ip: str) -> bool:
    address = ipaddress.ip_address(ip.split("%")[0])
    mapped = getattr(address, "ipv4_mapped", None)
    return (mapped or address).is_loopback


@pytest.mark.slow
def test_a_local_ray_instance_listens_on_loopback_only():
    import ray

    assert start_ray(CollectConfig(backend="ray", workers=2))
    try:
        actor = ray.remote(num_cpus=0)(type("Probe", (), {"ping": lambda self: 1})).remote()
        assert ray.get(actor.ping.remote()) == 1  # a worker process exists and answers
        listening = _listening_addresses()
    finally:
        stop_ray()
    assert sum(len(v) for v in listening.values()) >= 3, listening  # GCS, raylet, workers
    exposed = {name: ips for name, ips in listening.items() if not all(_is_loopback(ip) for ip in ips)}
    assert not exposed, f"listening beyond loopback: {exposed}"
    assert os.environ.get("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER") is None  # restored for later users
