# A sharded evaluation as a Kubernetes Indexed Job: one pod per shard, then one merge.
#
#   kubectl apply -f deploy/k8s-eval.yaml
#   kubectl wait --for=condition=complete job/vla-lab-eval --timeout=4h
#   # then, from any pod or machine that mounts the volume:
#   vla-lab merge /results/shards/shard-*.json --json /results/eval.json
#
# Kubernetes sets JOB_COMPLETION_INDEX (0 … completions−1) in each pod of an Indexed Job; the
# pod runs `vla-lab eval ... --shard $JOB_COMPLETION_INDEX/<completions>` and writes
# /results/shards/shard-<i>.json to a shared volume. Keep SHARDS equal to `completions`.
# The image is any image holding the repository (the committed weights under assets/) and its
# release binary on PATH as `vla-lab` (`cargo install --path crate` in a Rust image); set it below.
# The evaluation's flags go in EVAL_ARGS, exactly as on the command line.
apiVersion: batch/v1
kind: Job
metadata:
  name: vla-lab-eval
spec:
  completionMode: Indexed
  completions: 4
  parallelism: 4
  backoffLimit: 4
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: eval
          image: vla-lab:latest
          workingDir: /repo
          env:
            - name: SHARDS
              value: "4"
            - name: EVAL_ARGS
              value: "--policy hybrid --suite all --episodes-per-task 50 --seed 0"
          command: ["/bin/sh", "-c"]
          args:
            - >-
              mkdir -p /results/shards &&
              exec vla-lab eval $EVAL_ARGS --threads 2
              --shard "$JOB_COMPLETION_INDEX/$SHARDS"
              --json "/results/shards/shard-$JOB_COMPLETION_INDEX.json"
          resources:
            requests: { cpu: "2", memory: 4Gi }
            limits: { cpu: "2", memory: 4Gi }
          volumeMounts:
            - { name: results, mountPath: /results }
      volumes:
        # A ReadWriteMany claim every shard's pod can write to (create it first, or swap in any
        # shared volume your cluster offers).
        - name: results
          persistentVolumeClaim:
            claimName: vla-lab-results
