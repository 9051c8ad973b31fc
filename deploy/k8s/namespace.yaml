apiVersion: v1
kind: Namespace
metadata:
  name: irl
  labels:
    app.kubernetes.io/part-of: irl
