# One pod per replica with a stable name (handgraph-0, handgraph-1, ...) that is its replica
# name, and a PersistentVolumeClaim per pod for its journal: a pod that dies comes back with the
# same name on the same volume, so its sessions come back where their ids say (docs/deployment.md).
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: handgraph
  labels:
    app.kubernetes.io/name: handgraph
spec:
  serviceName: handgraph            # the headless Service: per-pod DNS names
  replicas: 3
  podManagementPolicy: Parallel     # replicas are independent: start and replace them together
  persistentVolumeClaimRetentionPolicy:
    whenScaled: Retain              # scaled back up, a replica finds its sessions again
    whenDeleted: Retain
  selector:
    matchLabels:
      app.kubernetes.io/name: handgraph
  template:
    metadata:
      labels:
        app.kubernetes.io/name: handgraph
    spec:
      terminationGracePeriodSeconds: 40   # more than drain_s + grace_s (server.toml)
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        fsGroup: 10001                    # the journal's volume is writable by the server
      containers:
        - name: handgraph
          image: registry.example.org/handgraph:0.1.0   # an image with handgraph installed
          command: ["handgraph"]
          args:
            - serve
            - --config
            - /etc/handgraph/config/server.toml
            - --replica-name
            - $(POD_NAME)
          env:
            - name: POD_NAME
              valueFrom:
                fieldRef:
                  fieldPath: metadata.name
          ports:
            - name: grpc
              containerPort: 50051
            - name: metrics
              containerPort: 9464
          # The standard gRPC health service, answered outside the RPC cap; NOT_SERVING while
          # draining, so the pod leaves the Service's DNS before it stops taking calls.
          readinessProbe:
            grpc:
              port: 50051
            periodSeconds: 5
          livenessProbe:
            grpc:
              port: 50051
            initialDelaySeconds: 30   # a restart recovers sessions before it serves
            periodSeconds: 10
          resources:
            requests:
              cpu: "4"
              memory: 4Gi
            limits:
              memory: 8Gi
          volumeMounts:
            - name: journal
              mountPath: /var/lib/handgraph
            - name: config
              mountPath: /etc/handgraph/config
              readOnly: true
            - name: secret
              mountPath: /etc/handgraph/secret
              readOnly: true
      volumes:
        - name: config
          configMap:
            name: handgraph-config
        - name: secret
          secret:
            secretName: handgraph-secret
  volumeClaimTemplates:
    - metadata:
        name: journal
      spec:
        accessModes: ["ReadWriteOnce"]
        resources:
          requests:
            storage: 20Gi
