# Optional (needs KEDA in the cluster): scale the workers on the job stream. KEDA's redis-streams
# scaler reads the consumer group's pending count (XPENDING: delivered, not yet acknowledged);
# lagCount (queued entries the group has not delivered yet, Redis 7) makes a backlog scale up too.
apiVersion: keda.sh/v1alpha1
kind: ScaledObject
metadata:
  name: quadcloud-worker
  labels: {app.kubernetes.io/name: quadcloud, app.kubernetes.io/component: worker}
spec:
  scaleTargetRef:
    name: quadcloud-worker
  minReplicaCount: 1
  maxReplicaCount: 16
  cooldownPeriod: 300
  triggers:
    - type: redis-streams
      metadata:
        address: quadcloud-redis:6379
        stream: qc:queue
        consumerGroup: workers
        pendingEntriesCount: "1"
        lagCount: "2"
