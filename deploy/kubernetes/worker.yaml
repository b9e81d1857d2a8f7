# quadcloud workers (--role worker): take jobs from the Redis stream, run the engine, serve only
# /livez, /readyz and /metrics. SIGTERM drains: the running job may finish within --grace
# (QUADCLOUD_GRACE), else it is handed back to the queue; terminationGracePeriodSeconds is longer.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: quadcloud-worker
  labels: {app.kubernetes.io/name: quadcloud, app.kubernetes.io/component: worker}
spec:
  replicas: 2
  selector:
    matchLabels: {app.kubernetes.io/name: quadcloud, app.kubernetes.io/component: worker}
  template:
    metadata:
      labels: {app.kubernetes.io/name: quadcloud, app.kubernetes.io/component: worker}
    spec:
      terminationGracePeriodSeconds: 60
      securityContext: {runAsNonRoot: true, runAsUser: 10001, fsGroup: 10001}
      containers:
        - name: worker
          image: quadcloud:latest
          env:
            - {name: QUADCLOUD_ROLE, value: worker}
            - {name: QUADCLOUD_REDIS_URL, value: "redis://quadcloud-redis:6379/0"}
            - {name: QUADCLOUD_STORE_DIR, value: /data}
            - {name: QUADCLOUD_WORKERS, value: "1"}
            - {name: QUADCLOUD_GRACE, value: "45"}
            - {name: QUADCLOUD_LEASE, value: "30"}
          ports:
            - name: http
              containerPort: 8080
          livenessProbe:
            httpGet: {path: /livez, port: http}
            periodSeconds: 10
            failureThreshold: 3
          readinessProbe:
            httpGet: {path: /readyz, port: http}
            periodSeconds: 5
            failureThreshold: 2
          resources:
            requests: {cpu: "2", memory: 2Gi}
            limits: {memory: 8Gi}
          volumeMounts:
            - name: store
              mountPath: /data
      volumes:
        - name: store
          persistentVolumeClaim: {claimName: quadcloud-store}
