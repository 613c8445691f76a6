"""Robot, instrument and scene models, and the loader (pydrake).

The model files live in the top-level ``models/`` folder, shipped in the wheel as the package
``vf_drake._models`` and registered with Drake as the ROS package ``vf_drake_models``, so that
``package://vf_drake_models/lwr4plus.urdf`` resolves. Nothing comes from ``package://drake_models``
(that one is downloaded from the internet).

Files (SI units):
  lwr4plus.urdf    KUKA LWR 4+: base ``lwr_base`` (frame B), joints ``lwr_joint_1..7``, links
                   ``lwr_link_1..7``, flange frame ``lwr_flange`` (F, the origin of lwr_link_7),
                   one actuator per joint, limits of the real arm, inertial parameters of Gaz et al.
                   (ICRA 2016; see the file's header).
  instrument.urdf  the paper's aluminium bar (12.8 mm, 600 mm, 0.2085 kg), link ``instrument`` = F,
                   frame ``instrument_tip`` (T) = F moved 0.6 m along z.
  scene.sdf        model ``vf_scene``: table, abdomen phantom shell with a trocar opening, tissue;
                   frames ``trocar`` (C) and ``tissue``, all in the scene frame S (link
                   ``scene_root``), welded to the world at X_WS.

Default layout, robot base B at the world origin and X_WS = identity (numbers also in scene.sdf):
  trocar C          p_BC = (0.50, 0.0, 0.40) m, on the mid-wall of the phantom's top
  tissue plane      z = 0.28 m (0.12 m below C), centred under C, 0.40 x 0.36 m
  table top         z = 0.12 m; phantom half-cylinder about the y axis through (x, z) = (0.50, 0.12),
                    radius 0.28 m, y in [-0.20, 0.20]
  reachable tissue  with the instrument through C the tip reaches the tissue for x in about
                    [0.525, 0.625] m, |y| <= 0.15 m (in front of C, the bar pointing down and away
                    from the robot; every joint >= 15 deg inside its limits for x in [0.55, 0.60]);
                    behind C the wrist hits joint 6's limit. DEFAULT_WORKSPACE_CENTER =
                    (0.575, 0.0, 0.28) m is the middle of that band: put targets and paths there.

Typical use::

    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step=1e-3)
    parser = Parser(plant)
    lwr = add_lwr(plant, parser)          # arm welded at X_WB, instrument welded to the flange
    add_scene(plant, parser)
    plant.Finalize()
    X_BT = plant.CalcRelativeTransform(context, base_frame(plant), tip_frame(plant))
"""

from __future__ import annotations

import functools
import importlib.resources
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import Frame, ModelInstanceIndex

PACKAGE_NAME = "vf_drake_models"
LWR_URL = f"package://{PACKAGE_NAME}/lwr4plus.urdf"
INSTRUMENT_URL = f"package://{PACKAGE_NAME}/instrument.urdf"
SCENE_URL = f"package://{PACKAGE_NAME}/scene.sdf"

LWR_MODEL = "lwr4plus"
INSTRUMENT_MODEL = "instrument"
SCENE_MODEL = "vf_scene"

LWR_JOINTS = tuple(f"lwr_joint_{i}" for i in range(1, 8))
LWR_LINKS = tuple(f"lwr_link_{i}" for i in range(1, 8))
LWR_ACTUATORS = tuple(f"lwr_actuator_{i}" for i in range(1, 8))
BASE_FRAME = "lwr_base"  # B, the body frame of the base link
FLANGE_FRAME = "lwr_flange"  # F, coincident with the body frame of lwr_link_7
INSTRUMENT_LINK = "instrument"  # body frame coincident with F once welded
TIP_FRAME = "instrument_tip"  # T = F translated instrument_length() along z_F
SCENE_ROOT = "scene_root"  # S, the scene's single (welded) link
TROCAR_FRAME = "trocar"  # C
TISSUE_FRAME = "tissue"  # on the tissue's top surface, under C, z up

TOOL_DIAMETER = 0.0128  # [m]
ALUMINIUM_DENSITY = 2700.0  # [kg/m^3]

# Default scene numbers in B (= W = S by default) [m]; scene.sdf holds the same values.
DEFAULT_TROCAR_P_BC = (0.50, 0.0, 0.40)
TISSUE_HEIGHT = 0.28
TISSUE_SIZE = (0.40, 0.36, 0.004)
TABLE_HEIGHT = 0.12
DEFAULT_WORKSPACE_CENTER = (0.575, 0.0, 0.28)


def default_trocar() -> np.ndarray:
    """Trocar point C in the robot base frame B for the default layout, p_BC [m], shape (3,)."""
    return np.array(DEFAULT_TROCAR_P_BC, dtype=float)


def default_tissue_height() -> float:
    """Height of the tissue's top surface above the robot base B for the default layout [m]."""
    return TISSUE_HEIGHT


def models_dir() -> Path:
    """The folder holding package.xml and the model files: the one beside this package (the
    wheel's vf_drake/_models, or the checkout's models/), else the package vf_drake._models (an
    editable install maps it onto the checkout it was made from)."""
    here = Path(__file__).resolve().parent
    for path in (here / "_models", here.parent / "models"):
        if (path / "package.xml").is_file():
            return path
    try:
        path = Path(str(importlib.resources.files("vf_drake._models")))
        if (path / "package.xml").is_file():
            return path
    except (ModuleNotFoundError, TypeError):
        pass
    raise FileNotFoundError("vf-drake model files not found (no vf_drake._models, no ../models)")


@functools.cache
def instrument_length() -> float:
    """The length [m] of the simulated instrument, flange F to tip T, read from its model file
    (instrument.urdf, frame TIP_FRAME = F translated along z_F, R_FT = I): the one home of the
    simulated instrument's length; a scenario's robot.tool_length must equal it to be simulated
    (``check_tool_length``). Raises ValueError if the frame is missing or not along z_F."""
    path = models_dir() / "instrument.urdf"
    tip = next((f for f in ET.parse(path).getroot().iter("frame") if f.get("name") == TIP_FRAME), None)
    if tip is None:
        raise ValueError(f"{path}: no frame {TIP_FRAME!r}")
    xyz = [float(v) for v in tip.get("xyz", "0 0 0").split()]
    rpy = [float(v) for v in tip.get("rpy", "0 0 0").split()]
    if len(xyz) != 3 or xyz[0] != 0.0 or xyz[1] != 0.0 or xyz[2] <= 0.0 or any(rpy):
        raise ValueError(f"{path}: frame {TIP_FRAME!r} must be the flange moved along +z (xyz='0 0 L', rpy='0 0 0'), "
                         f"got xyz={tip.get('xyz')!r} rpy={tip.get('rpy')!r}")
    return xyz[2]


def check_tool_length(tool_length: float) -> None:
    """Refuse (ValueError, one line naming robot.tool_length) an instrument length [m] other than
    the simulated instrument's (``instrument_length``, to 1e-12 m)."""
    length = instrument_length()
    if not abs(float(tool_length) - length) <= 1e-12:
        raise ValueError(f"robot.tool_length = {float(tool_length):g} m differs from the simulated instrument's "
                         f"{length:g} m (models/instrument.urdf, frame {TIP_FRAME}); set it to {length:g}")


def add_package_paths(parser: Parser) -> None:
    """Register the package ``vf_drake_models`` (idempotent)."""
    package_map = parser.package_map()
    if not package_map.Contains(PACKAGE_NAME):
        package_map.AddPackageXml(str(models_dir() / "package.xml"))


def _parser(plant: MultibodyPlant, parser: Parser | None) -> Parser:
    if parser is None:
        parser = Parser(plant)
    add_package_paths(parser)
    return parser


def add_instrument(
    plant: MultibodyPlant, parent_frame: Frame, parser: Parser | None = None
) -> ModelInstanceIndex:
    """Add the 600 mm aluminium bar welded with its link frame on ``parent_frame`` (the flange)."""
    parser = _parser(plant, parser)
    (instance,) = parser.AddModels(url=INSTRUMENT_URL)
    plant.WeldFrames(parent_frame, plant.GetFrameByName(INSTRUMENT_LINK, instance), RigidTransform())
    return instance


def add_lwr(
    plant: MultibodyPlant,
    parser: Parser | None = None,
    X_WB: RigidTransform | None = None,
    with_instrument: bool = True,
) -> ModelInstanceIndex:
    """Add the LWR 4+ with its base welded to the world at X_WB (default identity).

    With ``with_instrument`` the bar is added as the model instance ``instrument`` and welded to the
    flange, which gives the frame TIP_FRAME. Returns the arm's model instance (7 positions,
    7 actuators; the instrument adds none).
    """
    parser = _parser(plant, parser)
    (instance,) = parser.AddModels(url=LWR_URL)
    plant.WeldFrames(
        plant.world_frame(),
        plant.GetFrameByName(BASE_FRAME, instance),
        RigidTransform() if X_WB is None else X_WB,
    )
    if with_instrument:
        add_instrument(plant, plant.GetFrameByName(FLANGE_FRAME, instance), parser)
    return instance


def add_scene(
    plant: MultibodyPlant, parser: Parser | None = None, X_WS: RigidTransform | None = None
) -> ModelInstanceIndex:
    """Add table, phantom, trocar port and tissue, welded to the world at X_WS (default identity).

    With the robot base at the world origin and X_WS = identity the trocar is DEFAULT_TROCAR_P_BC and
    the tissue surface at TISSUE_HEIGHT; read the frames TROCAR_FRAME and TISSUE_FRAME otherwise.
    """
    parser = _parser(plant, parser)
    (instance,) = parser.AddModels(url=SCENE_URL)
    plant.WeldFrames(
        plant.world_frame(),
        plant.GetFrameByName(SCENE_ROOT, instance),
        RigidTransform() if X_WS is None else X_WS,
    )
    return instance


def base_frame(plant: MultibodyPlant) -> Frame:
    """The robot base frame B."""
    return plant.GetFrameByName(BASE_FRAME)


def flange_frame(plant: MultibodyPlant) -> Frame:
    """The flange frame F."""
    return plant.GetFrameByName(FLANGE_FRAME)


def tip_frame(plant: MultibodyPlant) -> Frame:
    """The instrument tip frame T (needs add_lwr(..., with_instrument=True))."""
    return plant.GetFrameByName(TIP_FRAME)


def trocar_frame(plant: MultibodyPlant) -> Frame:
    """The trocar frame C of the scene (needs add_scene)."""
    return plant.GetFrameByName(TROCAR_FRAME)
