"""docs/parameters.md against the nodes: every declared parameter documented, defaults true."""

from pathlib import Path
import re

from natosc_ros.controller import ControllerNode
from natosc_ros.identifier import IdentifierNode
import pytest
from rclpy.parameter import Parameter
from sim_node.node import SimulatorNode

DOCS = Path(__file__).resolve().parents[1] / 'docs' / 'parameters.md'
NODES = {'sim': SimulatorNode, 'controller': ControllerNode, 'identifier': IdentifierNode}
#: Parameters rclpy declares on every node.
RCLPY = {'use_sim_time', 'start_type_description_service'}


def documented(section: str) -> dict:
    """Read a node's table: parameter name to its default cell."""
    text = DOCS.read_text().split(f'\n## {section}\n', 1)[1].split('\n## ', 1)[0]
    rows = {}
    for line in text.splitlines():
        cells = [cell.strip() for cell in line.split('|')[1:-1]]
        if len(cells) == 4 and cells[0].startswith('`'):
            for name in re.findall(r'`([a-z_0-9]+)`', cells[0]):
                rows[name] = cells[2]
    return rows


@pytest.mark.parametrize('section', list(NODES))
def test_every_declared_parameter_is_documented_and_none_else(ros, tmp_path, section):
    """The node's declared parameters are exactly the rows of its table in the docs."""
    node = ros.add(NODES[section](context=ros.context, parameter_overrides=[
        Parameter('arm', value='arm_2dof.yaml')]))
    declared = set(node.list_parameters([], 0).names) - RCLPY
    assert declared == set(documented(section))


@pytest.mark.parametrize('section', list(NODES))
def test_every_numeric_default_in_the_docs_is_the_nodes(ros, section):
    """A default written as a plain number in the docs is the value the node starts with."""
    node = ros.add(NODES[section](context=ros.context, parameter_overrides=[
        Parameter('arm', value='arm_2dof.yaml')]))
    checked = 0
    for name, cell in documented(section).items():
        number = re.fullmatch(r'(-?[0-9.]+(?:e-?[0-9]+)?)(?: = off)?', cell)
        if number and node.has_parameter(name):
            value = node.get_parameter(name).value
            assert value == pytest.approx(float(number.group(1))), name
            checked += 1
    assert checked >= 3
