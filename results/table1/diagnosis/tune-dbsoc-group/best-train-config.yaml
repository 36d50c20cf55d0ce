# the best recipe of `telesocial tune`, trial 9 (validation only)
# command: telesocial tune --policy dbsoc --task group --data data/tracker/group.mcap --trials 14 --minutes-per-trial 4 --storage sqlite:///data/tune/dbsoc-group.db --study dbsoc-group --out results/table1/diagnosis/tune-dbsoc-group
# revision: 5aab1066204b
# date: 2026-12-22
lr: 0.0006202868261379978
lr_schedule: cosine
patience: 3
seq_len: 40
standardise_outputs: false
weight_decay: 0.01
