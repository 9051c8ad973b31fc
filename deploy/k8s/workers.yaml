# Rollout workers: stateless, scale by replicas (kubectl -n irl scale
# deployment irl-worker --replicas=50). They reconnect with backoff when the
# learner restarts, and a killed worker's tasks go to the others.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: irl-worker
  namespace: irl
  labels:
    app.kubernetes.io/name: irl
    app.kubernetes.io/component: worker
    app.kubernetes.io/part-of: irl
spec:
  replicas: 2
  selector:
    matchLabels:
      app.kubernetes.io/name: irl
      app.kubernetes.io/component: worker
  template:
    metadata:
      labels:
        app.kubernetes.io/name: irl
        app.kubernetes.io/component: worker
        app.kubernetes.io/part-of: irl
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "9101"
        prometheus.io/path: /metrics
    spec:
      terminationGracePeriodSeconds: 10
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
      containers:
        - name: worker
          image: irl:latest
          imagePullPolicy: IfNotPresent
          command: ["irl-worker"]
          args:
            - --server=http://irl-learner:50051
            - --token-file=/secrets/worker-token
            - --slots=2
            - --name=$(POD_NAME)
            - --metrics-listen=0.0.0.0:9101
            - --log-format=json
          env:
            - name: POD_NAME
              valueFrom:
                fieldRef:
                  fieldPath: metadata.name
          ports:
            - name: metrics
              containerPort: 9101
          livenessProbe:
            httpGet:
              path: /metrics
              port: metrics
            periodSeconds: 20
          resources:
            requests:
              cpu: "2"
              memory: 1Gi
            limits:
              memory: 4Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: tokens
              mountPath: /secrets
              readOnly: true
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: tmp
          emptyDir: {}
        - name: tokens
          secret:
            secretName: irl-tokens
            items:
              - key: worker-token
                path: worker-token
