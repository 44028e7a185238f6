"""Sub-commands of `groundstation`: each module registers its own (see groundstation.cli)."""
