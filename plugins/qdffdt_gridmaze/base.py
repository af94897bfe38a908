"""What the maze suites on gymnasium-robotics' grid mazes share (Maze2D's PointMaze, AntMaze)."""

from __future__ import annotations

import gymnasium as gym

from qdffdt_bench.plugin import Suite, contained_tempdir, env_name, paper_abbreviation

from .planner import cell_errors


def make_maze_env(env_id: str, **kwargs) -> gym.Env:
    """``gym.make(env_id, **kwargs)`` for a gymnasium-robotics maze, leaving no file in the system temp dir (its
    maze builder writes one there per env and never deletes it: see ``contained_tempdir``). The ids are
    registered here, not only when the suite is built: an env made in another process (an async evaluation's
    worker, which receives the suite unpickled, its ``__init__`` not run) must find them too."""
    import gymnasium_robotics

    gym.register_envs(gymnasium_robotics)
    with contained_tempdir():
        return gym.make(env_id, **kwargs)


def walls(maze: list[list]) -> list[list[int]]:
    """A maze map as 0 (free) / 1 (wall), whatever marks ("r", "g", "c") its free cells carry."""
    return [[1 if c == 1 else 0 for c in row] for row in maze]


def marked(maze: list[list], mark: str) -> list[list[int]]:
    """The [row, col] cells a maze map marks ``mark`` ("g" goal, "r" start; either case: our maze2d eval map
    writes "G")."""
    return [[r, c] for r, row in enumerate(maze) for c, v in enumerate(row) if isinstance(v, str) and v.lower() == mark]


def declared_map(env: dict) -> list[list] | None:
    """The maze map a declared env spec uses: its ``maze_map`` kwarg, else its registered env's (None if neither)."""
    maze = env["kwargs"].get("maze_map")
    if maze is None and env["id"] in gym.registry:
        maze = gym.spec(env["id"]).kwargs.get("maze_map")
    return maze


class GridMazeSuite(Suite):
    """Registers gymnasium-robotics' envs, reads an env's grid, and checks a spec's env id and cells.

    Subclasses set ``name``/``options_model`` (with an ``env_id`` option) and say which cells a spec
    names (``spec_cells``), and ``spec_path`` (the spec file in their own package)."""

    def __init__(self) -> None:
        import gymnasium_robotics

        gym.register_envs(gymnasium_robotics)
        self._behavior: dict[tuple, dict] = {}  # behaviour scores, per options (the same for every variant)

    def paper_dataset_name(self, task: str) -> str:
        """The suite and the maze, shortened as the paper's Table 2 has them (maze2d-u, antmaze-u-d)."""
        return f"{self.name}-{paper_abbreviation(task)}"

    @staticmethod
    def base_map(env_id: str) -> list[list[int]]:
        """The env's maze grid as 0 (free) / 1 (wall), whatever start/goal marks its registration carries."""
        return walls(gym.spec(env_id).kwargs["maze_map"])

    def spec_cells(self, options) -> tuple[tuple[str, list], ...]:
        """((option name, [(row, col), ...]), ...): the cells a spec names, each checked against the grid."""
        return ()

    def check(self, spec) -> list[str]:
        o = self.options(spec)
        if o.env_id not in gym.registry:
            return [f"options.env_id: {o.env_id!r} is not a registered gymnasium env"]
        return cell_errors(o.env_id, self.base_map(o.env_id), self.spec_cells(o))

    # -------------------------------------------------------------------- what a dataset declares
    def marked_cells(self, spec) -> dict[str, tuple[int, int]]:
        """The cells the task fixes, by the mark a maze map gives them: ``{"g": goal}`` (and ``"r"``: start)."""
        return {}

    def declared_fields(self, spec, declared: dict) -> list[tuple]:
        """The env's name, the walls of the map the data were collected on (``env_spec.kwargs.maze_map``, or the
        registered env's own), and every cell that map fixes as a goal (``g``) or start (``r``) against the
        task's. Maps with no fixed cell (random goals, as D4RL's and most Minari data) pass on walls alone."""
        o = self.options(spec)
        env = declared["env_spec"]
        # the agent (AntMaze / PointMaze), not the whole name: AntMaze_Medium_Diverse_GR is AntMaze_Medium's maze
        # with every free cell a possible start and goal, which the walls and cells below compare
        fields = [("env_spec.id (agent)", (env_name(env["id"]) or "").split("_")[0], env_name(o.env_id).split("_")[0])]
        maze = declared_map(env)
        if maze is None:
            return fields
        fields.append(("env_spec.kwargs.maze_map (walls)", walls(maze), self.base_map(o.env_id)))
        for mark, cell in self.marked_cells(spec).items():
            # Only "g"/"r" fix cells ("c" cells are random starts and goals); our maze2d eval map writes "G".
            # Data whose goals were drawn among several g cells suit a task whose goal is one of them.
            cells = marked(maze, mark)
            if cells:
                fields.append((f"env_spec.kwargs.maze_map ({'goal' if mark == 'g' else 'start'} cells)",
                               [list(cell)] if list(cell) in cells else cells, [list(cell)]))
        return fields

    def declared_hint(self, spec, declared: dict, field: str) -> str | None:
        """For a fixed cell of the data's map: the ``--set`` that makes the task evaluate the data's own cell."""
        if "cells)" not in field:
            return None
        option = "goal_cell" if "goal" in field else "start_cell"
        cells = marked(declared_map(declared["env_spec"]), "g" if "goal" in field else "r")
        if len(cells) != 1 or option not in type(self.options(spec)).model_fields:
            return None
        return f", or `--set options.{option}=[{cells[0][0]},{cells[0][1]}]` to evaluate the data's own {option[:-5]}"

    def dataset_protocol(self, spec, declared: dict) -> dict:
        """The dataset's eval env as this task: its map's fixed cells (``r`` → ``options.start_cell`` where the
        task has one, ``g`` → ``options.goal_cell``), on the same walls — an eval map of other walls (Minari's
        umaze eval spec mirrors the maze) is refused: the task's maze is the registered env's."""
        o = self.options(spec)
        env = declared["eval_env_spec"]
        maze = declared_map(env) or []
        if walls(maze) != self.base_map(o.env_id):
            from qdffdt_bench.plugin import DatasetError

            raise DatasetError(f"eval.protocol = dataset: '{spec.data.dataset_id}' declares its evaluation on a map "
                               f"with other walls ({walls(maze)}) than {o.env_id}'s; the task cannot become it")
        options = {}
        for mark, field in (("r", "start_cell"), ("g", "goal_cell")):
            cells = marked(maze, mark)
            if field in type(o).model_fields and len(cells) == 1:
                options[field] = cells[0]
        return {"options": options} if options else {}
