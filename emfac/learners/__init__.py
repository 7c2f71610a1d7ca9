"""The learners: one per algorithm, each owning its critic, loss, optimisers and update rule
(``base.py`` has the interface and the shared TD3/DDPG update). ``emfac.registry.LEARNERS``
names them by ``algo.name``; the trainer builds the recipe's learner and calls its
``update(batch)``.
"""
