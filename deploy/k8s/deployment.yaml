# Replicas of the stateless service. Readiness (GET /readyz) decides whether a pod receives
# traffic from the Service; liveness (GET /healthz) restarts a pod whose HTTP stack hangs.
# The distribution file is loaded before the listener binds, so a pod that answers at all is
# ready; the startup probe covers the load time of a large file.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: cmm-accuracy
spec:
  replicas: 3
  revisionHistoryLimit: 5
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxUnavailable: 0
      maxSurge: 1
  selector:
    matchLabels:
      app: cmm-accuracy
  template:
    metadata:
      labels:
        app: cmm-accuracy
    spec:
      # Longer than the preStop pause plus --shutdown-grace-ms, so requests in flight finish.
      terminationGracePeriodSeconds: 20
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        seccompProfile:
          type: RuntimeDefault
      topologySpreadConstraints:
        - maxSkew: 1
          topologyKey: kubernetes.io/hostname
          whenUnsatisfiable: ScheduleAnyway
          labelSelector:
            matchLabels:
              app: cmm-accuracy
      containers:
        - name: cmm-accuracy
          image: cmm-accuracy:latest
          imagePullPolicy: IfNotPresent
          args: ["serve"]
          ports:
            - name: http
              containerPort: 8080
          env:
            - name: CMM_ADDR
              value: 0.0.0.0:8080
            - name: CMM_TRAFFIC
              value: /data/distribution.ctd
            - name: CMM_LOG_FORMAT
              value: json
            - name: CMM_SHUTDOWN_GRACE_MS
              value: "10000"
            # One compute thread and one I/O thread per CPU of the limit (rounded up).
            - name: CMM_POOL_THREADS
              valueFrom:
                resourceFieldRef:
                  resource: limits.cpu
            - name: CMM_WORKER_THREADS
              valueFrom:
                resourceFieldRef:
                  resource: limits.cpu
          resources:
            requests:
              cpu: 500m
              memory: 256Mi
            limits:
              cpu: "2"
              memory: 1Gi
          volumeMounts:
            - name: distribution
              mountPath: /data
              readOnly: true
          startupProbe:
            httpGet:
              path: /readyz
              port: http
            periodSeconds: 2
            failureThreshold: 30
          readinessProbe:
            httpGet:
              path: /readyz
              port: http
            periodSeconds: 5
            timeoutSeconds: 2
            failureThreshold: 2
          livenessProbe:
            httpGet:
              path: /healthz
              port: http
            periodSeconds: 10
            timeoutSeconds: 3
            failureThreshold: 3
          lifecycle:
            # Keep serving while the endpoint removal reaches every node's proxy.
            preStop:
              exec:
                command: ["sleep", "5"]
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
      volumes:
        - name: distribution
          persistentVolumeClaim:
            claimName: cmm-distribution
            readOnly: true
