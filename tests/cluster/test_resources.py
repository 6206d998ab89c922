"""What the workflow asks of a scheduler, without a cluster: per-rule resources (GPU only for the GPU
stages on CUDA), the SLURM profile and its partitions, the Hydra submitit launcher config."""

import re
from pathlib import Path
from types import SimpleNamespace

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[2]
PROFILE = ROOT / "workflow" / "profiles" / "slurm"


def _dry_run_jobs(snakemake_tiny, workdir, *args) -> list:
    """(rule, resources) of every job a dry run of the tiny workflow plans."""
    r = snakemake_tiny.run(workdir, "-n", *args)
    text = r.stdout + r.stderr
    assert r.returncode == 0, text[-3000:]
    jobs = []
    for block in re.split(r"\n(?=(?:local)?rule \w+:)", text):
        m = re.match(r"(?:local)?rule (\w+):", block)
        if not m or m.group(1) == "all":
            continue
        res = re.search(r"^\s+resources: (.*)$", block, re.M)
        pairs = dict(kv.split("=", 1) for kv in res.group(1).split(", ")) if res else {}
        jobs.append((m.group(1), pairs))
    return jobs


GPU_RULES = {"reconstruct", "evaluate", "animate_avatar"}


@pytest.mark.parametrize("device, wants_gpu", [("cuda", True), ("cuda:1", True), ("cpu", False), ("auto", False)])
def test_only_the_gpu_stages_request_a_gpu_and_only_on_cuda(snakemake_tiny, tmp_path, device, wants_gpu):
    jobs = _dry_run_jobs(snakemake_tiny, tmp_path, "--config", f"device={device}")
    rules = {rule for rule, _ in jobs}
    assert {"generate_subject", "reconstruct", "evaluate", "table"} <= rules
    for rule, res in jobs:
        expected = "1" if (wants_gpu and rule in GPU_RULES) else "0"
        assert res.get("gpu", "0") == expected, (device, rule, res)
        # every job states its memory and time limit (minutes), for --mem and -t on SLURM
        assert int(res["mem_mb"]) >= 1000 and int(res["runtime"]) >= 1, (rule, res)


def test_paper_preset_asks_for_gpus_and_more_memory_and_time(snakemake_tiny, tmp_path):
    jobs = _dry_run_jobs(snakemake_tiny, tmp_path, "--config", "preset=paper", "device=auto", "guidance={backend: own}")
    by_rule = {}
    for rule, res in jobs:
        by_rule.setdefault(rule, res)
    # device auto + the paper preset means CUDA: the reconstruction and the prior training get a GPU
    assert by_rule["reconstruct"]["gpu"] == "1" and by_rule["train_prior"]["gpu"] == "1"
    assert by_rule["train_prior"]["cpus_per_task"] == "8"  # its render workers
    assert by_rule["generate_subject"].get("gpu", "0") == "0" and by_rule["table"].get("gpu", "0") == "0"
    test = dict(_dry_run_jobs(snakemake_tiny, tmp_path, "--config", "device=cuda"))
    assert int(by_rule["reconstruct"]["mem_mb"]) > int(test["reconstruct"]["mem_mb"])
    assert int(by_rule["reconstruct"]["runtime"]) > int(test["reconstruct"]["runtime"])


def test_slurm_profile_is_accepted_by_snakemake(snakemake_tiny, tmp_path):
    # every key is a Snakemake or SLURM-executor option (an unknown one is an error); a dry run needs no cluster
    r = snakemake_tiny.run(tmp_path, "--workflow-profile", str(PROFILE), "-n")
    out = r.stdout + r.stderr
    assert r.returncode == 0, out[-3000:]
    assert f"Using workflow specific profile {PROFILE}" in out
    profile = yaml.safe_load((PROFILE / "config.yaml").read_text())
    assert profile["executor"] == "slurm" and (PROFILE / profile["slurm-partition-config"]).is_file()


class _Resources(dict):
    def __getattr__(self, key):
        return self[key]


def _job(**resources):
    return SimpleNamespace(name="job", threads=1, resources=_Resources(resources))


def test_profile_partitions_send_gpu_jobs_to_the_gpu_partition():
    pytest.importorskip("snakemake_executor_plugin_slurm", reason="the cluster extra is not installed")
    from snakemake_executor_plugin_slurm.partitions import get_best_partition, read_partition_file

    parts = read_partition_file(PROFILE / "partitions.yaml")  # the executor's own reader and validation
    log = SimpleNamespace(info=lambda *a: None, warning=lambda *a: None, debug=lambda *a: None)
    assert get_best_partition(parts, _job(gpu=1, mem_mb=32000, runtime=480), log) == "gpu"
    assert get_best_partition(parts, _job(gpu=0, mem_mb=2000, runtime=30), log) == "cpu"
    assert get_best_partition(parts, _job(mem_mb=1000, runtime=10), log) == "cpu"


def test_hydra_slurm_launcher_config_composes():
    pytest.importorskip("hydra_plugins.hydra_submitit_launcher", reason="the cluster extra is not installed")
    from hydra import compose, initialize_config_dir
    from hydra.utils import instantiate

    import havefun.reconstruct  # noqa: F401  (registers the structured configs)

    with initialize_config_dir(version_base="1.3", config_dir=str(ROOT / "configs")):
        cfg = compose("reconstruct", overrides=["hydra/launcher=slurm", "hydra.launcher.partition=gpu-long",
                                                "data.subject_dir=x", "out_dir=y"], return_hydra_config=True)
    launcher = cfg.hydra.launcher
    assert launcher._target_ == "hydra_plugins.hydra_submitit_launcher.submitit_launcher.SlurmLauncher"
    assert launcher.partition == "gpu-long" and launcher.gpus_per_node == 1 and launcher.timeout_min == 480
    obj = instantiate(launcher)  # what Hydra builds for a multirun (submits nothing yet)
    assert obj.params["gpus_per_node"] == 1 and obj.params["submitit_folder"].endswith("/.submitit/%j")
