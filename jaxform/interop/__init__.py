"""The formation task behind the MARL community's interfaces: `pettingzoo.parallel_env` (PettingZoo's
ParallelEnv, numpy in and out) and `jaxmarl.make` (JaxMARL's MultiAgentEnv, jittable and vmappable).
Both wrap `core.FilteredEnv`: jaxform's env with the safety filter between the actions and the robots."""
