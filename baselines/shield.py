"""The safety layer for any UAV policy: :mod:`recon_env.policies.shield`, re-exported
here (the implementation lives in ``recon_env`` so that ``recon-env benchmark``, which never
imports ``baselines``, can use it: policy specs ``SPEC+shield``)."""

from recon_env.policies.shield import ShieldFactory, UAVShield, shielded

__all__ = ["ShieldFactory", "UAVShield", "shielded"]
