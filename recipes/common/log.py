"""One row per episode: a CSV file in the run folder, and optionally a TorchRL logger."""

from __future__ import annotations

import csv
import os
import uuid
from pathlib import Path

import tqdm
from omegaconf import DictConfig, OmegaConf


class EpisodeLog:
    """One CSV row per episode in the run folder, plus optional wandb / TensorBoard via TorchRL.

    The CSV is appended to and flushed after every row, so a killed run keeps what it logged; on
    resume the rows past the checkpoint are dropped so the log matches the restored state. The
    ``csv`` and ``tensorboard`` backends write into the run folder itself (``scalars/``, the
    event files); wandb into its ``wandb/``, one wandb run per run folder.
    """

    def __init__(
        self,
        run_dir: Path,
        cfg: DictConfig,
        fields: list[str],
        resume_episode: int | None = None,
    ):
        self.path = run_dir / "episodes.csv"
        self.fields = ["episode", *[f for f in fields if f != "episode"]]
        rows = []
        if resume_episode is not None and self.path.exists():
            with self.path.open() as f:
                rows = [r for r in csv.DictReader(f) if int(r["episode"]) < resume_episode]
        with self.path.open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=self.fields, restval="")
            writer.writeheader()
            writer.writerows(rows)
        self.backend = None
        if cfg.logger.backend:
            from torchrl.record.loggers import get_logger

            # TorchRL's loggers write into log_dir/exp_name: the run folder itself.
            log_dir, name, extra = str(run_dir.parent), run_dir.name, {}
            if cfg.logger.backend == "wandb":
                os.environ.setdefault("WANDB_MODE", cfg.logger.wandb_mode)
                # One wandb run per run folder: a resumed run logs on into the run it started.
                id_file = run_dir / "wandb_id.txt"
                if resume_episode is None or not id_file.exists():
                    id_file.write_text(uuid.uuid4().hex[:12])
                run_id = id_file.read_text().strip()
                extra["wandb_kwargs"] = {"project": cfg.logger.project, "id": run_id}
                log_dir = str(run_dir)  # wandb's own files go to run_dir/wandb
            self.backend = get_logger(
                cfg.logger.backend, logger_name=log_dir, experiment_name=name, **extra
            )
            if cfg.logger.backend == "wandb":  # so that runs can be told apart and filtered
                self.backend.log_hparams(OmegaConf.to_container(cfg, resolve=True))

    def log(self, row: dict) -> None:
        with self.path.open("a", newline="") as f:
            csv.DictWriter(f, fieldnames=self.fields, restval="").writerow(row)
        if self.backend is not None:
            step = int(row["episode"])
            for key, value in row.items():
                if isinstance(value, int | float) and key != "episode":
                    self.backend.log_scalar(key, value, step=step)


def episode_bar(cfg: DictConfig, start_episode: int, desc: str):
    """The episodes from ``start_episode`` on, as a tqdm bar counting ``k/N`` of the whole run."""
    return tqdm.tqdm(
        range(start_episode, cfg.collector.episodes),
        desc=desc,
        unit="ep",
        initial=start_episode,
        total=cfg.collector.episodes,
    )
