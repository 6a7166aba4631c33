"""Trained policies: the Q-network and the policy file format."""

from daa_service.policy.policy_file import (
    Envelope,
    Policy,
    PolicyError,
    PolicyMetadata,
    load_policy,
    save_policy,
)

__all__ = ["Envelope", "Policy", "PolicyError", "PolicyMetadata", "load_policy", "save_policy"]
