"""Ground station for the GT-MAB miniature blimp: FBL + HOCBF control over NatNet, Zenoh and a Pi bridge."""

__version__ = "0.1.0"
