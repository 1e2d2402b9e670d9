"""Combine the job datasets of a study into the study dataset (atomic write).

The results are the job files of a study batched per packing, or the solves files of one
batched per scene (read as records: no dataset per solve).
"""

from granmod import io
from granmod.errors import ReadError
from granmod.study import dataset
from granmod.study.jobs import read_solves


def solves_records(solves):
    """The records of ``[path, [[ks_kn, method], ...]]`` entries, in that order."""
    out = []
    for path, wanted in solves:
        held = {(float(r.attrs["ks_kn"]), str(r.attrs["method"])): r for r in read_solves(path)}
        for ks_kn, method in wanted:
            try:
                out.append(held[float(ks_kn), str(method)])
            except KeyError:
                raise ReadError(f"{path}: no solve at Ks/Kn {ks_kn:g}, method {method}") from None
    return out


# PLR0913: waived: the rule's params as keywords
def main(input, output, *, study_name, jobs, config, packing_keys, loads, scenes, solves):  # noqa: PLR0913
    """Read the job files and the solves files; write the study dataset."""
    packings = {
        (scene, int(seed)): io.read_packing(p)
        for (scene, seed), p in zip(packing_keys, input.packings, strict=True)
    }
    results = [io.read_result(p) for p in jobs] + solves_records(solves)
    ds = dataset.combine(
        results, packings=packings, loads=loads, study=study_name, config=config, scenes=scenes
    )
    dataset.write_study(ds, output.study)


if "snakemake" in globals():
    from workflow_support import run_script

    run_script(snakemake, main)  # noqa: F821 - injected by Snakemake's script directive
