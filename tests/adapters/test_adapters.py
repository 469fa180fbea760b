"""The gymnax and Gymnasium adapters, checked against each library's own expectations."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

gymnax_env = pytest.importorskip("jaxnav.adapters.gymnax_env", reason="the gymnax extra is not installed")
gymnasium_env = pytest.importorskip("jaxnav.adapters.gymnasium_env", reason="the gymnasium extra is not installed")
import gymnasium  # noqa: E402  (after the skips above)

from jaxnav.env.discs import Discs  # noqa: E402


@pytest.mark.slow
@pytest.mark.parametrize("flatten", [False, True])
def test_gymnax_spaces_contain_what_reset_and_step_return(flatten):
    """Also with discs that tumble at every step: the adapter passes its step key to their draws."""
    env = gymnax_env.GymnaxNavEnv.from_map("room16.png", discs=Discs(count=2, tumble=1.0), flatten=flatten, max_steps=20)
    params = env.default_params
    obs, state = env.reset(jax.random.PRNGKey(0), params)
    space = env.observation_space(params)
    assert bool(space.contains(obs))
    action = env.action_space(params).sample(jax.random.PRNGKey(1))
    assert bool(env.action_space(params).contains(action))
    obs, state, reward, terminated, truncated, info = env.step(jax.random.PRNGKey(2), state, action, params)
    assert bool(space.contains(obs)) and reward.shape == () and "final_observation" in info
    if flatten:
        assert obs.shape == (11 * 11 * 2 + 2,)
        return  # the discs' motion does not depend on the observation's shape: checked once, below
    straight = gymnax_env.GymnaxNavEnv.from_map("room16.png", discs=2, max_steps=20)  # the same step, no tumbling
    _, s0 = straight.reset(jax.random.PRNGKey(0), straight.default_params)
    s1 = straight.step(jax.random.PRNGKey(2), s0, action, straight.default_params)[1]
    speed = lambda s: np.linalg.norm(np.asarray(s.obstacles.vel), axis=1)
    assert np.abs(np.asarray(state.obstacles.vel) - np.asarray(s1.obstacles.vel)).max() > 1e-3  # a new heading
    np.testing.assert_allclose(speed(state), speed(s1), rtol=1e-5)


def test_gymnax_loop_in_the_style_of_purejaxrl():
    """jit(vmap) over environments and scan over steps, with gymnax's own auto-reset and time limit: a
    policy that heads for the goal finishes episodes, and the time limit truncates the others."""
    env = gymnax_env.GymnaxNavEnv.from_map("room16.png", flatten=True, max_steps=25)
    params = env.default_params
    n = 64

    def rollout(key):
        obs, state = jax.vmap(env.reset, (0, None))(jax.random.split(key, n), params)

        def body(carry, k):
            obs, state = carry
            action = jnp.clip(4.0 * obs[:, -2:], -1.0, 1.0)  # the goal vector: the last two entries
            obs, state, r, term, trunc, _ = jax.vmap(env.step, (0, 0, 0, None))(jax.random.split(k, n), state,
                                                                                   action, params)
            return (obs, state), (r, term, trunc)

        return jax.lax.scan(body, (obs, state), jax.random.split(key, 60))[1]

    r, term, trunc = jax.jit(rollout)(jax.random.PRNGKey(0))
    assert r.shape == (60, n) and int(term.sum()) > n // 2 and int(trunc.sum()) > 0
    assert not bool(jnp.any(term & trunc))


def test_gymnasium_env_passes_the_env_checker():
    from gymnasium.utils.env_checker import check_env
    env = gymnasium.make("jaxnav/Nav-v0", map="room16.png", max_steps=30, disable_env_checker=True)
    check_env(env.unwrapped, skip_render_check=True)
    obs, _ = env.reset(seed=3)
    assert env.observation_space.contains(obs)
    total, done = 0.0, False
    for _ in range(30):
        obs, r, term, trunc, info = env.step(env.action_space.sample())
        total += r
        if term or trunc:
            done = True
            break
    assert done and np.isfinite(total)  # 30 steps: the goal is reached or the time limit ends the episode


@pytest.mark.slow
def test_gymnasium_vector_env_steps_every_env_at_once():
    envs = gymnasium.make_vec("jaxnav/Nav-v0", num_envs=32, vectorization_mode="vector_entry_point", map="room16.png",
                              max_steps=20, flatten=True, discs=Discs(count=1, turn=0.5, tumble=0.2, stop=0.2))
    # the vector env passes its keys to the discs' draws
    obs, _ = envs.reset(seed=0)
    assert obs.shape == (32, 11 * 11 * 2 + 2) and envs.observation_space.contains(obs)
    ended = 0
    for _ in range(25):
        obs, r, term, trunc, info = envs.step(envs.action_space.sample())
        assert r.shape == (32,) and obs.dtype == np.float32
        done = term | trunc
        ended += int(done.sum())
        assert np.array_equal(info["_final_obs"], done) and info["final_obs"].shape == obs.shape
    assert ended >= 32  # every environment reached the 20-step limit once
    envs.close()


@pytest.mark.slow
def test_gymnasium_renders_the_episode_as_eval_draws_it(capfd):
    """render_mode="rgb_array" through gymnasium.make, and "rgb_array_list" through its wrapper: frames of
    the map, the agent's path and the discs; the picture changes as the agent moves."""
    env = gymnasium.make("jaxnav/Nav-v0", discs=1, map="room16.png", max_steps=30, render_mode="rgb_array",
                         disable_env_checker=True)
    env.reset(seed=0)
    first = env.render()
    assert first.dtype == np.uint8 and first.ndim == 3 and first.shape[2] == 3 and first.shape[0] > 16 * 2
    env.step(np.array([1.0, 1.0], np.float32))
    later = env.render()
    assert later.shape == first.shape and not np.array_equal(first, later)
    assert (first == 0).all(axis=2).any() and (first == 255).all(axis=2).any()  # walls black, free cells white
    listed = gymnasium.make("jaxnav/Nav-v0", map="room16.png", max_steps=30, render_mode="rgb_array_list")
    listed.reset(seed=0)
    listed.step(listed.action_space.sample())
    assert len(listed.render()) == 2
    with pytest.raises(ValueError, match="render_mode 'ansi'"):
        gymnasium_env.GymnasiumNavEnv(map="room16.png", render_mode="ansi")


def test_gymnax_renders_a_state():
    env = gymnax_env.GymnaxNavEnv.from_map("room16.png", discs=2, max_steps=20)
    _, state = env.reset(jax.random.PRNGKey(0), env.default_params)
    picture = env.render(state)
    assert picture.dtype == np.uint8 and picture.shape[2] == 3
    assert (np.abs(picture.astype(int) - [120, 60, 180]).sum(axis=2) == 0).any()  # the discs, in their colour


def test_map_options_pass_through_make_and_from_map(capfd):
    """A map whose corridors are 4 cells wide has no free cell with clearance 3 (the default), so it
    needs min_clearance; geodesic guidance says what it computes before it does."""
    from jaxnav.maps.errors import MapError
    with pytest.raises(MapError, match="clearance"):
        gymnax_env.GymnaxNavEnv.from_map("room16.png", min_clearance=50.0)
    env = gymnasium.make("jaxnav/Nav-v0", map="room16.png", min_clearance=1.0, min_goal_dist=2.0,
                         guidance="geodesic", disable_env_checker=True)
    assert "geodesic distance fields of room16.png" in capfd.readouterr().err
    obs, _ = env.reset(seed=1)
    assert env.observation_space.contains(obs)
    near = gymnax_env.GymnaxNavEnv.from_map("room16.png", min_goal_dist=2.0).default_params.map.pairs
    far = gymnax_env.GymnaxNavEnv.from_map("room16.png", min_goal_dist=8.0).default_params.map.pairs
    dist = lambda p: np.linalg.norm(np.asarray(p[:, :2] - p[:, 2:], float), axis=1)
    assert dist(near).min() < 8.0 <= dist(far).min()


@pytest.mark.slow
def test_a_robot_passes_the_gymnasium_env_checker():
    """A diff-drive robot with a body and lidar: the spaces hold the scan and the four-entry goal part."""
    from gymnasium.utils.env_checker import check_env

    from jaxnav.env.robot import Robot
    robot = Robot(radius=0.5, drive="diff", sensor="lidar", beams=32)
    env = gymnasium.make("jaxnav/Nav-v0", map="room16.png", max_steps=30, robot=robot, discs=2,
                         disable_env_checker=True)
    check_env(env.unwrapped, skip_render_check=True)
    obs, _ = env.reset(seed=1)
    assert obs["patch"].shape == (32, 2) and obs["goal"].shape == (4,) and env.observation_space.contains(obs)
    genv = gymnax_env.GymnaxNavEnv.from_map("room16.png", robot=robot, flatten=True, max_steps=20)
    o, s = genv.reset(jax.random.PRNGKey(0), genv.default_params)
    assert o.shape == (32 + 4,) and bool(genv.observation_space(genv.default_params).contains(o))
