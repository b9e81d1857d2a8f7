# Redis 7 for quadcloud: one pod, AOF on its own volume (appendonly yes). Records, the job stream
# and the event streams live here; losing it (not its pod) loses the jobs' state.
apiVersion: v1
kind: Service
metadata:
  name: quadcloud-redis
  labels: {app.kubernetes.io/name: quadcloud, app.kubernetes.io/component: redis}
spec:
  clusterIP: None
  selector: {app.kubernetes.io/name: quadcloud, app.kubernetes.io/component: redis}
  ports:
    - name: redis
      port: 6379
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: quadcloud-redis
  labels: {app.kubernetes.io/name: quadcloud, app.kubernetes.io/component: redis}
spec:
  serviceName: quadcloud-redis
  replicas: 1
  selector:
    matchLabels: {app.kubernetes.io/name: quadcloud, app.kubernetes.io/component: redis}
  template:
    metadata:
      labels: {app.kubernetes.io/name: quadcloud, app.kubernetes.io/component: redis}
    spec:
      containers:
        - name: redis
          image: redis:7
          args: ["redis-server", "--appendonly", "yes", "--appendfsync", "everysec", "--save", "", "--dir", "/data"]
          ports:
            - name: redis
              containerPort: 6379
          readinessProbe:
            exec: {command: ["redis-cli", "ping"]}
            periodSeconds: 5
          livenessProbe:
            tcpSocket: {port: 6379}
            periodSeconds: 10
          resources:
            requests: {cpu: 100m, memory: 256Mi}
            limits: {memory: 1Gi}
          volumeMounts:
            - name: data
              mountPath: /data
  volumeClaimTemplates:
    - metadata:
        name: data
      spec:
        accessModes: ["ReadWriteOnce"]
        resources:
          requests: {storage: 2Gi}
