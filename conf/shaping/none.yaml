# Plain Q(lambda): no shaping (F = 0).
defaults:
  - shaping_schema
  - _self_
name: none
