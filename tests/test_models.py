"""Tests of the model files and the loader (vf_drake/models.py)."""

import math
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, MultibodyPlant
from pydrake.multibody.tree import RevoluteJoint
from pydrake.systems.framework import DiagramBuilder

from vf_drake import models as M

Q_MAX_DEG = [170, 120, 170, 120, 170, 120, 170]
QD_MAX_DEG = [110, 110, 128, 128, 204, 184, 184]
TAU_MAX = [176, 176, 100, 100, 100, 38, 38]
AXES = [(0, 0, 1), (0, -1, 0), (0, 0, 1), (0, 1, 0), (0, 0, 1), (0, -1, 0), (0, 0, 1)]
OFFSETS = [0.11, 0.2005, 0.20, 0.20, 0.20, 0.19, 0.078]
Z_FLANGE = 1.1785


def make_plant(scene=False, with_instrument=True, time_step=0.0):
    plant = MultibodyPlant(time_step)
    parser = Parser(plant)
    arm = M.add_lwr(plant, parser, with_instrument=with_instrument)
    if scene:
        M.add_scene(plant, parser)
    plant.Finalize()
    return plant, arm


@pytest.fixture(scope="module")
def arm_plant():
    return make_plant()


def random_q(rng, n):
    q_max = np.radians(Q_MAX_DEG)
    return rng.uniform(-q_max, q_max, size=(n, 7))


def test_models_dir_has_all_files():
    d = M.models_dir()
    for name in ("package.xml", "lwr4plus.urdf", "instrument.urdf", "scene.sdf"):
        assert (d / name).is_file(), name
    assert ET.parse(d / "package.xml").getroot().findtext("name") == M.PACKAGE_NAME


def test_no_drake_models_urls():
    d = M.models_dir()
    for path in list(d.rglob("*.urdf")) + list(d.rglob("*.sdf")) + list(d.rglob("*.yaml")):
        assert "package://drake_models" not in path.read_text(), path


def test_package_resolves_and_is_idempotent():
    plant = MultibodyPlant(0.0)
    parser = Parser(plant)
    M.add_package_paths(parser)
    M.add_package_paths(parser)
    assert parser.package_map().Contains(M.PACKAGE_NAME)
    assert parser.package_map().GetPath(M.PACKAGE_NAME) == str(M.models_dir())


def test_joints_actuators_limits(arm_plant):
    plant, arm = arm_plant
    assert plant.num_positions() == 7
    assert plant.num_velocities() == 7
    assert plant.num_actuators() == 7
    assert plant.num_actuated_dofs(arm) == 7
    for i, name in enumerate(M.LWR_JOINTS):
        joint = plant.GetJointByName(name, arm)
        assert isinstance(joint, RevoluteJoint)
        assert joint.position_start() == i
        np.testing.assert_allclose(joint.position_lower_limits(), [-math.radians(Q_MAX_DEG[i])], rtol=1e-12)
        np.testing.assert_allclose(joint.position_upper_limits(), [math.radians(Q_MAX_DEG[i])], rtol=1e-12)
        np.testing.assert_allclose(joint.velocity_upper_limits(), [math.radians(QD_MAX_DEG[i])], rtol=1e-12)
        np.testing.assert_allclose(joint.velocity_lower_limits(), [-math.radians(QD_MAX_DEG[i])], rtol=1e-12)
        np.testing.assert_allclose(joint.revolute_axis(), AXES[i], atol=0)
        assert joint.default_damping() > 0
        actuator = plant.GetJointActuatorByName(M.LWR_ACTUATORS[i], arm)
        assert actuator.joint().name() == name
        assert actuator.effort_limit() == pytest.approx(TAU_MAX[i])
    np.testing.assert_allclose(plant.GetEffortUpperLimits(), TAU_MAX)


def test_joint_frames_offsets_along_parent_z(arm_plant):
    plant, arm = arm_plant
    for i, name in enumerate(M.LWR_JOINTS):
        joint = plant.GetJointByName(name, arm)
        X_PJ = joint.frame_on_parent().GetFixedPoseInBodyFrame()
        X_CJ = joint.frame_on_child().GetFixedPoseInBodyFrame()
        np.testing.assert_allclose(X_PJ.translation(), [0, 0, OFFSETS[i]], atol=1e-15)
        np.testing.assert_allclose(X_PJ.rotation().matrix(), np.eye(3), atol=1e-15)
        np.testing.assert_allclose(X_CJ.GetAsMatrix4(), np.eye(4), atol=1e-15)


def test_masses_and_inertias_valid(arm_plant):
    plant, arm = arm_plant
    for name in (M.BASE_FRAME,) + M.LWR_LINKS:
        body = plant.GetBodyByName(name, arm)
        M_BBo_B = body.default_spatial_inertia()
        assert body.default_mass() > 0, name
        assert M_BBo_B.IsPhysicallyValid(), name
        I = M_BBo_B.Shift(M_BBo_B.get_com()).CalcRotationalInertia().CopyToFullMatrix3()
        ev = np.linalg.eigvalsh(I)
        assert ev.min() > 0, name
        assert ev[0] + ev[1] >= ev[2] * (1 + 1e-9), name  # strict triangle inequality


# Gaz, Flacco, De Luca, ICRA 2016: masses [kg], centres of mass [m] and inertias about the centre
# of mass (xx, yy, zz, xy, xz, yz) [kg m^2], in the DH frames of their LWR table.
GAZ_MASS = [4.1948152162, 4.2996847737, 3.658530333, 2.3846673548, 1.7035567183, 0.4000713156, 0.6501439811]
GAZ_COM = [
    (-0.0216387515, 0.01, -0.0376881829),
    (0.0003284751, -0.0041132249, 0.0823647642),
    (0.0002593328, 0.1137431845, -0.000100257),
    (-0.0014648843, -0.0000461, 0.148580959),
    (-0.0003791484, -0.0553526131, -0.0101255137),
    (0.0020739022, 0.0586184696, -0.044799983),
    (-0.0004601303, 0.0014789221, 0.0715608282),
]
GAZ_INERTIA = [
    (0.01, 0.0018932828, 0.01, 0.01, 0.01, 0.01),
    (0.0474108647, 0.05, 0.001601901, -0.00000621, 0.0001166457, -0.0009141575),
    (0.0469510749, 0.0008344566, 0.05, -0.000271431, 4.09e-8, -0.000577228),
    (0.0124233226, 0.0072708907, 0.0099884782, 0.000000225, -0.0005187982, -0.0005484476),
    (0.006322648, 0.0012020203, 0.0070806218, -0.0002163196, 0.00000652, -0.005),
    (0.0005278646, 0.0, 0.0034899625, 0.0000483, -0.0000375, -0.0010605344),
    (0.0, 0.0000323, 0.0001187527, -0.000000577, 0.0, 0.0),
]
DH_ALPHA = [math.pi / 2, -math.pi / 2, -math.pi / 2, math.pi / 2, math.pi / 2, -math.pi / 2, 0.0]
P_LI_DHI = [0.2005, 0.0, 0.20, 0.0, 0.19, 0.0, -0.078]  # DH origin in link frame i, along z


def expected_link_inertials():
    """The conversion described in lwr4plus.urdf: DH frame -> link frame, then projection."""
    out = []
    R = np.eye(3)
    for i in range(7):
        R = R @ RotationMatrix.MakeXRotation(DH_ALPHA[i]).matrix()
        xx, yy, zz, xy, xz, yz = GAZ_INERTIA[i]
        I_dh = np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]])
        I = R @ I_dh @ R.T
        p = np.array([0.0, 0.0, P_LI_DHI[i]]) + R @ np.array(GAZ_COM[i])
        S = np.trace(I) / 2 * np.eye(3) - I
        w, V = np.linalg.eigh(S)
        S = V @ np.diag(np.maximum(w, GAZ_MASS[i] * 0.02**2)) @ V.T
        out.append((GAZ_MASS[i], p, np.trace(S) * np.eye(3) - S))
    return out


def test_inertials_are_the_converted_published_values(arm_plant):
    plant, arm = arm_plant
    for i, (m, p, I) in enumerate(expected_link_inertials()):
        M_BBo_B = plant.GetBodyByName(M.LWR_LINKS[i], arm).default_spatial_inertia()
        assert M_BBo_B.get_mass() == pytest.approx(m, rel=1e-10)
        np.testing.assert_allclose(M_BBo_B.get_com(), p, atol=1e-10)
        I_model = M_BBo_B.Shift(M_BBo_B.get_com()).CalcRotationalInertia().CopyToFullMatrix3()
        np.testing.assert_allclose(I_model, I, atol=1e-10)
    # Link 4's published inertia is already valid and must be unchanged.
    xx, yy, zz, xy, xz, yz = GAZ_INERTIA[3]
    I4 = np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]])  # Rx(a1)...Rx(a4) = identity
    np.testing.assert_allclose(expected_link_inertials()[3][2], I4, atol=1e-15)


def test_the_instrument_length_has_one_home(arm_plant):
    """The simulated instrument's length is the model file's (frame instrument_tip, parsed): the
    plant's X_FT, the kinematics', the scenario's and the hardware I/O process's defaults (and the
    default scenario file) equal it; a scenario or tip kinematics of another length is refused by
    the simulated station with a one-line error naming robot.tool_length."""
    from vf_drake.hardware.io_process import IoConfig
    from vf_drake.kinematics import TOOL_LENGTH, LwrKinematics
    from vf_drake.scenario import RobotConfig, load_scenario
    from vf_drake.station import make_station

    tip = next(f for f in ET.parse(M.models_dir() / "instrument.urdf").getroot().iter("frame")
               if f.get("name") == M.TIP_FRAME)
    L = float(tip.get("xyz").split()[2])
    assert M.instrument_length() == L == TOOL_LENGTH == RobotConfig().tool_length == LwrKinematics().tool_length
    assert IoConfig().tool_length == L  # the hardware I/O process's default
    assert load_scenario(str(M.models_dir() / "scenarios" / "default.yaml")).robot.tool_length == L
    plant, _ = arm_plant
    context = plant.CreateDefaultContext()
    X_FT = plant.CalcRelativeTransform(context, M.flange_frame(plant), M.tip_frame(plant))
    np.testing.assert_allclose(X_FT.GetAsMatrix4(), RigidTransform([0.0, 0.0, L]).GetAsMatrix4(), atol=1e-15)
    M.check_tool_length(L)
    for bad in (L - 0.05, L + 1e-9):
        with pytest.raises(ValueError, match=r"^robot.tool_length = [\d.]+ m differs from the simulated instrument's 0.6 m \(models/instrument.urdf, frame instrument_tip\); set it to 0.6$"):
            M.check_tool_length(bad)
    with pytest.raises(ValueError, match=r"^robot.tool_length = 0.55 m differs"):
        make_station(load_scenario(data="robot: {tool_length: 0.55}\n"))
    with pytest.raises(ValueError, match=r"^robot.tool_length = 0.5 m differs"):
        make_station(kin=LwrKinematics(tool_length=0.5))


def test_instrument_mass_and_inertia(arm_plant):
    plant, _ = arm_plant
    body = plant.GetBodyByName(M.INSTRUMENT_LINK)
    r, L = M.TOOL_DIAMETER / 2, M.instrument_length()
    m = M.ALUMINIUM_DENSITY * math.pi * r * r * L
    assert body.default_mass() == pytest.approx(m, rel=1e-9)
    assert m == pytest.approx(0.2085, abs=1e-4)
    M_BBo_B = body.default_spatial_inertia()
    assert M_BBo_B.IsPhysicallyValid()
    np.testing.assert_allclose(M_BBo_B.get_com(), [0, 0, L / 2], atol=1e-15)
    I = M_BBo_B.Shift(M_BBo_B.get_com()).CalcRotationalInertia().CopyToFullMatrix3()
    np.testing.assert_allclose(np.diag(I), [m * (3 * r * r + L * L) / 12] * 2 + [m * r * r / 2], rtol=1e-9)


def test_tip_is_0p6_beyond_flange_along_z(arm_plant):
    plant, _ = arm_plant
    context = plant.CreateDefaultContext()
    rng = np.random.default_rng(1)
    for q in random_q(rng, 20):
        plant.SetPositions(context, q)
        X_FT = plant.CalcRelativeTransform(context, M.flange_frame(plant), M.tip_frame(plant))
        np.testing.assert_allclose(X_FT.GetAsMatrix4(), RigidTransform([0, 0, 0.6]).GetAsMatrix4(), atol=1e-14)
        X_7F = plant.CalcRelativeTransform(context, plant.GetFrameByName("lwr_link_7"), M.flange_frame(plant))
        np.testing.assert_allclose(X_7F.GetAsMatrix4(), np.eye(4), atol=1e-15)


def test_zero_configuration_stretched_up(arm_plant):
    plant, _ = arm_plant
    context = plant.CreateDefaultContext()
    B = M.base_frame(plant)
    X_BT = plant.CalcRelativeTransform(context, B, M.tip_frame(plant))
    np.testing.assert_allclose(X_BT.GetAsMatrix4(), RigidTransform([0, 0, Z_FLANGE + 0.6]).GetAsMatrix4(), atol=1e-14)
    heights = {"lwr_link_2": 0.3105, "lwr_link_4": 0.7105, "lwr_link_6": 1.1005, M.FLANGE_FRAME: Z_FLANGE}
    for name, z in heights.items():
        p = plant.CalcRelativeTransform(context, B, plant.GetFrameByName(name)).translation()
        np.testing.assert_allclose(p, [0, 0, z], atol=1e-14)


def test_base_welded_at_X_WB():
    plant = MultibodyPlant(0.0)
    X_WB = RigidTransform(RollPitchYaw(0, 0, 0.3), [0.1, -0.2, 0.05])
    M.add_lwr(plant, X_WB=X_WB, with_instrument=False)
    plant.Finalize()
    assert not plant.HasFrameNamed(M.TIP_FRAME)
    context = plant.CreateDefaultContext()
    X = plant.CalcRelativeTransform(context, plant.world_frame(), M.base_frame(plant))
    np.testing.assert_allclose(X.GetAsMatrix4(), X_WB.GetAsMatrix4(), atol=1e-15)


def test_scene_parses_with_arm_and_matches_constants():
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step=1e-3)
    parser = Parser(plant)
    M.add_lwr(plant, parser)
    scene = M.add_scene(plant, parser)
    plant.Finalize()
    assert plant.num_positions() == 7 and plant.num_actuators() == 7
    context = plant.CreateDefaultContext()
    B = M.base_frame(plant)
    p_BC = plant.CalcRelativeTransform(context, B, M.trocar_frame(plant)).translation()
    np.testing.assert_allclose(p_BC, M.default_trocar(), atol=1e-15)
    p_B_tissue = plant.CalcRelativeTransform(context, B, plant.GetFrameByName(M.TISSUE_FRAME, scene)).translation()
    assert p_B_tissue[2] == pytest.approx(M.default_tissue_height(), abs=1e-15)
    inspector = scene_graph.model_inspector()
    assert len(plant.GetCollisionGeometriesForBody(plant.GetBodyByName(M.SCENE_ROOT, scene))) > 10
    # The tissue's top surface is at TISSUE_HEIGHT.
    tissue = [g for g in inspector.GetAllGeometryIds() if inspector.GetName(g).endswith("::tissue")]
    assert len(tissue) == 1
    X_SG = inspector.GetPoseInFrame(tissue[0])
    size = inspector.GetShape(tissue[0]).size()
    assert X_SG.translation()[2] + size[2] / 2 == pytest.approx(M.TISSUE_HEIGHT, abs=1e-12)
    # The default layout has no collision between the arm and the scene at a reaching posture.
    query = plant.get_geometry_query_input_port()
    diagram = builder.Build()
    dcontext = diagram.CreateDefaultContext()
    pcontext = plant.GetMyMutableContextFromRoot(dcontext)
    plant.SetPositions(pcontext, np.radians([0, 40, 0, -70, 0, -60, 0]))
    qo = query.Eval(pcontext)
    assert not qo.HasCollisions()


def test_trocar_reachable_with_tip_below_it():
    """Through the trocar, the tip reaches the tissue 0.12 m below it without any collision."""
    kin = pytest.importorskip("vf_drake.kinematics")
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlantSceneGraph(builder, time_step=1e-3)
    parser = Parser(plant)
    M.add_lwr(plant, parser)
    M.add_scene(plant, parser)
    plant.Finalize()
    diagram = builder.Build()
    context = plant.GetMyMutableContextFromRoot(diagram.CreateDefaultContext())
    k = kin.LwrKinematics()
    C = M.default_trocar()
    center = np.array(M.DEFAULT_WORKSPACE_CENTER)
    for dx in (-0.025, 0.0, 0.025):
        for dy in (-0.1, 0.0, 0.1):
            p_tip = center + [dx, dy, 0.008]  # just above the tissue (the bar end is tilted)
            z = (p_tip - C) / np.linalg.norm(p_tip - C)
            x = np.cross([0, 1, 0], z)
            x /= np.linalg.norm(x)
            X_BT = np.eye(4)
            X_BT[:3, :3] = np.column_stack([x, np.cross(z, x), z])
            X_BT[:3, 3] = p_tip
            sols = [k.inverse(X_BT, eta) for eta in np.linspace(-np.pi, np.pi, 24, endpoint=False)]
            sols = [sol for sol in sols if sol.ok]
            assert sols, p_tip
            assert 0.05 <= C[2] - p_tip[2] <= 0.15  # tip 0.12 m below the trocar
            free = 0
            for sol in sols:
                plant.SetPositions(context, sol.q)
                X = plant.CalcRelativeTransform(context, M.base_frame(plant), M.tip_frame(plant))
                np.testing.assert_allclose(X.GetAsMatrix4(), X_BT, atol=1e-9)
                p_F = plant.CalcRelativeTransform(context, M.base_frame(plant), M.flange_frame(plant)).translation()
                assert p_F[2] > C[2] + 0.2  # the flange stays well above the phantom
                query = plant.get_geometry_query_input_port().Eval(context)
                free += not query.HasCollisions()
            assert free > 0, p_tip  # some arm angle clears the table, phantom and tissue


def test_drake_fk_matches_numpy_kinematics(arm_plant):
    kin = pytest.importorskip("vf_drake.kinematics")
    plant, _ = arm_plant
    context = plant.CreateDefaultContext()
    k = kin.LwrKinematics()
    B, T = M.base_frame(plant), M.tip_frame(plant)
    rng = np.random.default_rng(20130611)
    worst = 0.0
    for q in random_q(rng, 1000):
        plant.SetPositions(context, q)
        X_drake = plant.CalcRelativeTransform(context, B, T).GetAsMatrix4()
        X_np = np.asarray(k.forward(q))
        worst = max(worst, np.abs(X_drake - X_np).max())
    assert worst <= 1e-12, worst
