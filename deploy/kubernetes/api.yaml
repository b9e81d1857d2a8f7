# quadcloud API replicas (--role api): uploads, jobs, results, events; no engine.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: quadcloud-api
  labels: {app.kubernetes.io/name: quadcloud, app.kubernetes.io/component: api}
spec:
  replicas: 2
  selector:
    matchLabels: {app.kubernetes.io/name: quadcloud, app.kubernetes.io/component: api}
  template:
    metadata:
      labels: {app.kubernetes.io/name: quadcloud, app.kubernetes.io/component: api}
    spec:
      terminationGracePeriodSeconds: 45
      securityContext: {runAsNonRoot: true, runAsUser: 10001, fsGroup: 10001}
      containers:
        - name: api
          image: quadcloud:latest
          env:
            - {name: QUADCLOUD_ROLE, value: api}
            - {name: QUADCLOUD_REDIS_URL, value: "redis://quadcloud-redis:6379/0"}
            - {name: QUADCLOUD_STORE_DIR, value: /data}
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
            requests: {cpu: 250m, memory: 256Mi}
            limits: {memory: 1Gi}
          volumeMounts:
            - name: store
              mountPath: /data
      volumes:
        - name: store
          persistentVolumeClaim: {claimName: quadcloud-store}
---
apiVersion: v1
kind: Service
metadata:
  name: quadcloud-api
  labels: {app.kubernetes.io/name: quadcloud, app.kubernetes.io/component: api}
spec:
  selector: {app.kubernetes.io/name: quadcloud, app.kubernetes.io/component: api}
  ports:
    - name: http
      port: 80
      targetPort: http
