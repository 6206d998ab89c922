"""havefun.plots: the loss-curve SVG of the workflow's report."""

import xml.etree.ElementTree as ET

import pytest

from havefun.plots import loss_curve_svg, main, read_losses


def _csv(path, rows):
    path.write_text("step,total,rgb,mask,verts\n" + "".join(f"{s},{t},{r},{m},{v}\n" for s, t, r, m, v in rows))
    return path


def test_svg_has_one_line_per_loss_term_and_a_legend(tmp_path):
    f = _csv(tmp_path / "losses.csv", [(0, 1.0, 0.5, 0.2, 100), (10, 0.5, 0.2, 0.0, 120), (20, 0.25, 0.1, 0.05, 130)])
    steps, series = read_losses(f)
    assert steps == [0.0, 10.0, 20.0] and list(series) == ["total", "rgb", "mask"]  # 'verts' is not a loss
    svg = loss_curve_svg(steps, series, title="t")
    root = ET.fromstring(svg)  # well-formed XML
    lines = root.findall("{http://www.w3.org/2000/svg}polyline")
    assert len(lines) == 3
    # the zero mask value is skipped on the log axis: 2 points, not 3
    assert len(lines[2].get("points").split()) == 2
    texts = [t.text for t in root.iter("{http://www.w3.org/2000/svg}text")]
    assert {"total", "rgb", "mask", "t"} <= set(texts)
    # higher loss is drawn higher (smaller y)
    ys = [float(p.split(",")[1]) for p in lines[0].get("points").split()]
    assert ys[0] < ys[1] < ys[2]


def test_cli_writes_svg_and_reports_bad_input(tmp_path, capsys):
    f = _csv(tmp_path / "losses.csv", [(0, 1.0, 0.5, 0.2, 1), (1, 0.9, 0.4, 0.1, 1)])
    assert main([str(f), str(tmp_path / "o.svg")]) == 0
    assert (tmp_path / "o.svg").read_text().startswith("<svg")
    assert main([str(tmp_path / "missing.csv"), str(tmp_path / "x.svg")]) == 1
    assert "no loss log" in capsys.readouterr().out and not (tmp_path / "x.svg").exists()
    bad = tmp_path / "bad.csv"
    bad.write_text("a,b\n1,2\n")
    assert main([str(bad), str(tmp_path / "y.svg")]) == 1
    assert "no 'step' column" in capsys.readouterr().out


def test_no_positive_values_is_an_error():
    with pytest.raises(ValueError, match="no positive finite"):
        loss_curve_svg([0, 1], {"total": [0.0, float("nan")]})
