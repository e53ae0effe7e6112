"""BenchMARL's standard experiment on the recon tasks (Hydra, like ``benchmarl/run.py``).

    python -m recon_env.benchmarl algorithm=mappo task=recon/uav_orbit [BenchMARL overrides]

The configuration is BenchMARL's own (``benchmarl/conf``: experiment, algorithm, model) with
this package's ``conf/task/recon/*.yaml`` on Hydra's search path.
"""

from __future__ import annotations

import hydra
from benchmarl.hydra_config import load_experiment_from_hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from recon_env.benchmarl import CONF_DIR  # importing it registers the recon tasks


@hydra.main(version_base=None, config_path=str(CONF_DIR), config_name="config")
def hydra_experiment(cfg: DictConfig) -> None:
    """Build the experiment from the Hydra config and run it (BenchMARL's ``run.py``)."""
    choices = HydraConfig.get().runtime.choices
    print(f"\nAlgorithm: {choices.algorithm}, Task: {choices.task}")
    print(OmegaConf.to_yaml(cfg))
    experiment = load_experiment_from_hydra(cfg, task_name=choices.task)
    experiment.run()


if __name__ == "__main__":
    hydra_experiment()
