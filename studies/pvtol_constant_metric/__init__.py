"""What a constant metric with a linear tangent gain certifies on the planar quadrotor's
domain: the floor SDP with one `(W, Y)` over a grid of the domain's state box scaled about
hover (`study`), and `python -m studies.pvtol_constant_metric` to write the table as JSON."""
