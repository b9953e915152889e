"""rotpen.params.resolve: the one reading of parameters, the same from a scenario, a params
file and an env."""

import pytest
import rotpen
from rotpen.params import resolve
from rotpen.scenario import params_of


def test_every_form_of_parameters_reads_the_same_everywhere(tmp_path):
    want = rotpen.Params.table1().replace(m_p=0.14)
    path = tmp_path / "p.toml"
    path.write_text('preset = "table1"\nm_p = 0.14\n')
    for form in (want, {"preset": "table1", "m_p": 0.14}, str(path), path):
        assert resolve(form) == params_of(form) == rotpen.Params.from_file(path) == want
    assert resolve("qube_servo2") == rotpen.Params.qube_servo2()
    pytest.importorskip("gymnasium")
    from rotpen.envs import RotpenEnv

    assert RotpenEnv(params={"preset": "table1", "m_p": 0.14}).nominal == want


@pytest.mark.parametrize("bad, match", [
    ("papr", r"params: must be a preset name"),
    ({"preset": "nope"}, r"params\.preset: must be one of"),
    ({"m_q": 1.0}, r"params: unknown parameter\(s\) \['m_q'\]"),
    ({"m_p": -1.0}, r"params: .*m_p"),
    (3.0, r"params: must be a table"),
    ("missing.toml", r"params file missing.toml: cannot read it"),
])
def test_bad_parameters_are_refused_naming_where(bad, match):
    with pytest.raises(ValueError, match=match):
        resolve(bad)
