# Scale on CPU: the compute pool keeps each replica CPU-bound under load, and a saturated
# pool sheds with 503 overloaded rather than queueing without bound.
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: cmm-accuracy
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: cmm-accuracy
  minReplicas: 3
  maxReplicas: 12
  metrics:
    - type: Resource
      resource:
        name: cpu
        target:
          type: Utilization
          averageUtilization: 70
  behavior:
    scaleDown:
      stabilizationWindowSeconds: 300
