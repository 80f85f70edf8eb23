"""What every learned planner shares (the cascade and the learned baselines): what the robot
observes and the checks against it (``observe``), expert data in memory for training
(``data``). Below ``cascade`` and ``baselines``; it knows no planner."""
