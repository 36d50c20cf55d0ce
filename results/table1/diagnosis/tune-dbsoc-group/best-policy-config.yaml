# the best recipe of `telesocial tune`, trial 9 (validation only)
# command: telesocial tune --policy dbsoc --task group --data data/tracker/group.mcap --trials 14 --minutes-per-trial 4 --storage sqlite:///data/tune/dbsoc-group.db --study dbsoc-group --out results/table1/diagnosis/tune-dbsoc-group
# revision: 5aab1066204b
# date: 2026-12-22
dropout: 0.1
history: 10
image:
  size: 64
  x_max: 4.0
  x_min: -4.0
  y_max: 4.0
  y_min: -4.0
