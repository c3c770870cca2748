# Bearer tokens and the server's TLS certificate, mounted at /etc/handgraph/secret. The values
# here are placeholders that the server refuses to start with; make the real one from files:
#   kubectl create secret generic handgraph-secret --from-file=tokens.txt \
#     --from-file=tls.crt=server.pem --from-file=tls.key=server.key
# The certificate must name every replica's DNS name (statefulset.yaml), e.g. with the SAN
# *.handgraph.<namespace>.svc.cluster.local.
apiVersion: v1
kind: Secret
metadata:
  name: handgraph-secret
  labels:
    app.kubernetes.io/name: handgraph
type: Opaque
stringData:
  tokens.txt: |
    # one "principal token" per line, tokens of 16 characters or more
    skill-backend REPLACE WITH A RANDOM TOKEN
  tls.crt: |
    REPLACE WITH THE SERVER CERTIFICATE CHAIN (PEM)
  tls.key: |
    REPLACE WITH THE SERVER PRIVATE KEY (PEM)
