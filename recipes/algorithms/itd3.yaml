# Independent TD3: own observation and action, twin critics, delayed policy updates.
algo:
  name: itd3
