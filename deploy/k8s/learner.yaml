# The learner: one replica (it owns the networks and the job store), its
# data directory on a PersistentVolumeClaim, so a restarted pod resumes
# every running job from its last checkpoint.
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: irl-learner
  namespace: irl
  labels:
    app.kubernetes.io/name: irl
    app.kubernetes.io/component: learner
    app.kubernetes.io/part-of: irl
spec:
  serviceName: irl-learner
  replicas: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: irl
      app.kubernetes.io/component: learner
  template:
    metadata:
      labels:
        app.kubernetes.io/name: irl
        app.kubernetes.io/component: learner
        app.kubernetes.io/part-of: irl
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "9100"
        prometheus.io/path: /metrics
    spec:
      # SIGTERM: every running job writes its checkpoint, then the server exits.
      terminationGracePeriodSeconds: 60
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
      containers:
        - name: learner
          image: irl:latest
          imagePullPolicy: IfNotPresent
          command: ["irl-server"]
          args:
            - --listen=0.0.0.0:50051
            - --data-dir=/data
            - --client-token-file=/secrets/client-token
            - --worker-token-file=/secrets/worker-token
            - --metrics-listen=0.0.0.0:9100
            - --log-format=json
            - --torch-threads=2
          ports:
            - name: grpc
              containerPort: 50051
            - name: metrics
              containerPort: 9100
          # The standard grpc.health.v1 service (no token needed).
          readinessProbe:
            grpc:
              port: 50051
            periodSeconds: 5
          livenessProbe:
            grpc:
              port: 50051
            initialDelaySeconds: 10
            periodSeconds: 10
            failureThreshold: 6
          resources:
            requests:
              cpu: "2"
              memory: 4Gi
            limits:
              memory: 16Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: data
              mountPath: /data
            - name: tokens
              mountPath: /secrets
              readOnly: true
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: tokens
          secret:
            secretName: irl-tokens
        - name: tmp
          emptyDir: {}
  volumeClaimTemplates:
    - metadata:
        name: data
      spec:
        accessModes: ["ReadWriteOnce"]
        resources:
          requests:
            storage: 20Gi
