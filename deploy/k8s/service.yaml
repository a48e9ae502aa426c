# Cluster-internal load balancing over the ready replicas (readiness decides membership).
apiVersion: v1
kind: Service
metadata:
  name: cmm-accuracy
spec:
  type: ClusterIP
  selector:
    app: cmm-accuracy
  ports:
    - name: http
      port: 80
      targetPort: http
      protocol: TCP
