# The traffic distribution, shared by every replica and mounted read-only. Fill it once
# (for example with a one-off pod that mounts it read-write and copies the output of
# `cmm-accuracy ingest`); the replicas only read it at start-up. A storage class with
# ReadOnlyMany support (NFS, CephFS, cloud file stores) is needed for several nodes.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: cmm-distribution
spec:
  accessModes:
    - ReadOnlyMany
  resources:
    requests:
      storage: 1Gi
