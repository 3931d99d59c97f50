"""The Param schema: ranges with one open end."""
import math

from bifocal_reid_ros.ros_io.parameters import Param


def test_a_minimum_without_a_maximum_is_an_open_range():
    param = Param("count", 3, "a count", min=1)
    integer_range = param.descriptor().integer_range[0]
    assert integer_range.from_value == 1 and integer_range.to_value == 2 ** 63 - 1
    assert param.reason(10 ** 9) is None
    assert "outside" in param.reason(0)


def test_a_maximum_without_a_minimum_is_an_open_range():
    param = Param("share", 0.5, "a share", max=1.0)
    floating_range = param.descriptor().floating_point_range[0]
    assert floating_range.from_value == -math.inf and floating_range.to_value == 1.0
    assert param.reason(-5.0) is None
    assert "outside" in param.reason(1.5)


def test_a_step_counts_from_the_minimum():
    param = Param("size", 5, "an odd size", min=3, max=11, step=2)
    assert param.reason(7) is None
    assert "multiple" in param.reason(6)


def test_an_open_range_declares_on_a_node_and_rejects_out_of_range_sets():
    import rclpy
    from rclpy.node import Node
    from rclpy.parameter import Parameter

    from bifocal_reid_ros.ros_io.parameters import ParameterSchema
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=0)
    try:
        node = Node("open_range_test", context=context, start_parameter_services=False)
        schema = ParameterSchema([Param("count", 3, "a count", min=1), Param("gain", 0.5, "a gain", max=2.0)])
        assert schema.declare(node) == {"count": 3, "gain": 0.5}
        assert node.set_parameters([Parameter("count", value=10 ** 6)])[0].successful
        assert not node.set_parameters([Parameter("count", value=0)])[0].successful
        assert node.set_parameters([Parameter("gain", value=-100.0)])[0].successful
        node.destroy_node()
    finally:
        rclpy.shutdown(context=context)
