import pytest
import torch

from fabrivla_rl.policies.jcac import Calibration, JCACModule, ScaleHeadConfig, make_head


def jcac_for_expert() -> JCACModule:
    """A JCAC module that fits the noisy expert's query summaries (39-dim context, 4-dim state).

    The MLP head is randomly initialised (seeded): σ varies with the input, which is all the
    collector tests need; calibration quality is tested in tests/policies/jcac.
    """
    torch.manual_seed(0)
    head = make_head(ScaleHeadConfig(kind="mlp", context_dim=39, state_dim=4, n_exec=5, action_dim=4, mlp_hidden=16))
    calibration = Calibration(
        alpha="1/10", n=99, q_hat=2.5, sigma_min=1e-3, head="random-mlp", calibration_fingerprint="test"
    )
    return JCACModule(head, calibration)


@pytest.fixture
def jcac():
    return jcac_for_expert()
