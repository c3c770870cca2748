# Headless: no virtual IP and no load balancing, one DNS name per replica,
# handgraph-N.handgraph.<namespace>.svc.cluster.local. Clients list those names
# (--servers / ReplicaRouter) and route each session to the replica its id names.
apiVersion: v1
kind: Service
metadata:
  name: handgraph
  labels:
    app.kubernetes.io/name: handgraph
spec:
  clusterIP: None
  selector:
    app.kubernetes.io/name: handgraph
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
    - name: metrics
      port: 9464
      targetPort: metrics
