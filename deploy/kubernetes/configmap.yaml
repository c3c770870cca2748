# The service's configuration file (docs/service.md), the same for every replica; each replica's
# name comes from its pod (statefulset.yaml: --replica-name $(POD_NAME)).
apiVersion: v1
kind: ConfigMap
metadata:
  name: handgraph-config
  labels:
    app.kubernetes.io/name: handgraph
data:
  server.toml: |
    [server]
    host = "0.0.0.0"
    port = 50051
    data_dir = "/var/lib/handgraph"      # the pod's PersistentVolumeClaim: its journal
    workers = 4                          # = the container's CPU request
    token_file = "/etc/handgraph/secret/tokens.txt"
    tls_cert = "/etc/handgraph/secret/tls.crt"
    tls_key = "/etc/handgraph/secret/tls.key"
    metrics_port = 9464
    journal_sync = "full"
    drain_s = 5                          # health NOT_SERVING this long before calls are refused
    grace_s = 20                         # then calls in flight get this long

    [limits]
    streams_per_worker = 1.5             # measured on 2 cores (docs/benchmarks.md): measure yours
    idle_timeout_s = 900
