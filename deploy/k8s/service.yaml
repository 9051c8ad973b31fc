apiVersion: v1
kind: Service
metadata:
  name: irl-learner
  namespace: irl
  labels:
    app.kubernetes.io/name: irl
    app.kubernetes.io/component: learner
    app.kubernetes.io/part-of: irl
spec:
  selector:
    app.kubernetes.io/name: irl
    app.kubernetes.io/component: learner
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
    - name: metrics
      port: 9100
      targetPort: metrics
