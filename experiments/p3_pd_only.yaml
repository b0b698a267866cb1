# P3 under PD alone: the run the ANN feed-forward is identified from (see p3_scara.yaml).
#   hil run experiments/p3_pd_only.yaml --out results/p3_pd
#   hil train-feedforward results/p3_pd -o experiments/p3_ff.npz
# In the lab, run it with --backend hardware --lab LAB.yaml and retrain from the real arm.
extends: p3_scara.yaml
experiment: p3_pd_only
controllers: {FLC: {enabled: false}, ANFC: {enabled: false}}
