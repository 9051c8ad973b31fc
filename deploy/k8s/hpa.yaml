# Optional: grow and shrink the workers with their CPU use (listed, commented
# out, in kustomization.yaml). Rollouts are CPU-bound, so busy workers mean
# the learner is waiting on rollouts.
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: irl-worker
  namespace: irl
  labels:
    app.kubernetes.io/part-of: irl
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: irl-worker
  minReplicas: 2
  maxReplicas: 50
  metrics:
    - type: Resource
      resource:
        name: cpu
        target:
          type: Utilization
          averageUtilization: 80
