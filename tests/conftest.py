import pytest


@pytest.fixture(scope="session")
def env_factory():
    """Real DoomEnvs, closed at the end of the session."""
    from alp.envs.doom_env import DoomEnv

    made = []

    def make(**kw):
        env = DoomEnv(**kw)
        made.append(env)
        return env

    yield make
    for e in made:
        e.close()


@pytest.fixture(scope="session")
def eval_set(tmp_path_factory):
    """A small real evaluation set (test split, 3 images per map)."""
    from alp.data.collect_eval import collect_eval

    out = tmp_path_factory.mktemp("eval") / "test"
    # Uniform views (min_instances=0): the set keeps images without any instance too.
    return collect_eval({}, "test", 3, out, seed=7, progress=False, min_instances=0)
