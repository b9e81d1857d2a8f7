# The shared store: inputs and results, mounted by every API replica and worker (ReadWriteMany:
# NFS, CephFS, EFS, Azure Files, ...). Files are published by rename after fsync.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: quadcloud-store
  labels: {app.kubernetes.io/name: quadcloud}
spec:
  accessModes: ["ReadWriteMany"]
  resources:
    requests: {storage: 50Gi}
