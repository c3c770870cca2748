"""The Kubernetes manifests of deploy/kubernetes/ (docs/deployment.md) agree with the server they
run: the container's arguments parse with `handgraph serve`'s own parser, and the configuration
they load (the ConfigMap's file, the Secret's files, the pod's name) is valid and matches the
ports, volumes and names the manifests declare. No cluster here: what a cluster would do with
them (scheduling, DNS, volume binding) is not tested."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from handgraph.clients.cli import serve
from handgraph.clients.cli.main import build_parser
from handgraph.service.auth import TokenFileError, read_tokens

MANIFESTS = Path(__file__).resolve().parents[2] / "deploy" / "kubernetes"


@pytest.fixture(scope="module")
def manifests() -> dict[str, dict]:
    """Each manifest by its kind; every file holds exactly one."""
    found = {}
    for path in sorted(MANIFESTS.glob("*.yaml")):
        documents = list(yaml.safe_load_all(path.read_text()))
        assert len(documents) == 1, f"{path.name}: one object per file"
        found[documents[0]["kind"]] = documents[0]
    assert set(found) == {"StatefulSet", "Service", "Secret", "ConfigMap"}
    return found


def mounted_files(manifests, tmp_path: Path, pod: dict) -> dict[str, Path]:
    """The ConfigMap's and the Secret's keys written as the pod would see them (under tmp_path):
    mount path -> the folder standing in for it."""
    container = pod["containers"][0]
    volumes = {volume["name"]: volume for volume in pod["volumes"]}
    folders = {}
    for mount in container["volumeMounts"]:
        folder = tmp_path / mount["name"]
        folder.mkdir()
        volume = volumes.get(mount["name"], {})
        if "configMap" in volume:
            assert volume["configMap"]["name"] == manifests["ConfigMap"]["metadata"]["name"]
            data = manifests["ConfigMap"]["data"]
        elif "secret" in volume:
            assert volume["secret"]["secretName"] == manifests["Secret"]["metadata"]["name"]
            data = manifests["Secret"]["stringData"]
        else:  # the journal's claim (checked below)
            data = {}
        for key, text in data.items():
            (folder / key).write_text(text)
        folders[mount["mountPath"]] = folder
    return folders


def test_the_pods_run_handgraph_serve_with_a_valid_configuration(manifests, tmp_path):
    stateful = manifests["StatefulSet"]
    pod = stateful["spec"]["template"]["spec"]
    container = pod["containers"][0]
    folders = mounted_files(manifests, tmp_path, pod)

    def local(text: str) -> str:
        for mount_path, folder in folders.items():
            text = text.replace(mount_path, str(folder))
        return text

    # The pod's name stands in for $(POD_NAME), as the kubelet expands it from the env entry.
    env = {entry["name"]: entry for entry in container["env"]}
    assert env["POD_NAME"]["valueFrom"]["fieldRef"]["fieldPath"] == "metadata.name"
    pod_name = f"{stateful['metadata']['name']}-{stateful['spec']['replicas'] - 1}"
    for mount_path, folder in folders.items():
        config_file = folder / "server.toml"
        if config_file.exists():
            config_file.write_text(local(config_file.read_text()))
    argv = [local(arg.replace("$(POD_NAME)", pod_name)) for arg in container["args"]]
    assert container["command"] == ["handgraph"]
    args = build_parser().parse_args(argv)
    assert args.func is serve.run
    config = serve.server_config(args)  # validated: the files it names exist, the name is a label

    assert config.replica_name == pod_name, "each replica is named after its pod"
    assert config.host == "0.0.0.0"
    ports = {port["name"]: port["containerPort"] for port in container["ports"]}
    assert ports == {"grpc": config.port, "metrics": config.metrics_port}
    assert container["readinessProbe"]["grpc"]["port"] == config.port == container["livenessProbe"]["grpc"]["port"]
    # The journal lives on the pod's own claim, so a restarted pod finds it again.
    claims = {claim["metadata"]["name"] for claim in stateful["spec"]["volumeClaimTemplates"]}
    journal_mount = next(mount for mount in container["volumeMounts"] if mount["name"] in claims)
    assert Path(config.data_dir) == folders[journal_mount["mountPath"]]
    assert config.token_file and config.tls_cert and config.tls_key
    # Kubernetes kills the pod after its grace period: it must outlast the server's drain.
    assert pod["terminationGracePeriodSeconds"] > config.drain_s + config.grace_s
    assert config.workers <= int(container["resources"]["requests"]["cpu"])
    # The placeholder Secret must be replaced: the server refuses its token file.
    with pytest.raises(TokenFileError):
        read_tokens(config.token_file)


def test_the_headless_service_names_each_replica(manifests):
    service, stateful = manifests["Service"], manifests["StatefulSet"]
    assert service["spec"]["clusterIP"] == "None", "headless: per-pod DNS, no load balancing of streams"
    assert stateful["spec"]["serviceName"] == service["metadata"]["name"]
    labels = stateful["spec"]["template"]["metadata"]["labels"]
    assert stateful["spec"]["selector"]["matchLabels"].items() <= labels.items()
    assert service["spec"]["selector"].items() <= labels.items()
    container_ports = {port["name"] for port in stateful["spec"]["template"]["spec"]["containers"][0]["ports"]}
    assert {port["targetPort"] for port in service["spec"]["ports"]} <= container_ports
    # Pod names are the replica names, within the 31 characters a replica name may have.
    assert len(f"{stateful['metadata']['name']}-{stateful['spec']['replicas'] - 1}") <= 31
