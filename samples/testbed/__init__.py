"""An independent test bed for `vidrecon diagnose` (issue 22): MuJoCo renders whose image formation
is not the equations diagnose fits. `generate(name, seed, out)` writes a case folder;
`VARIANTS` lists the variants; `score` compares a diagnosis with the truth. Sample/bench code:
nothing in vidrecon/ imports it."""
