"""Combine the job datasets of a study into the study dataset (atomic write).

The results are the job files of a study batched per packing, or the solves files of one
batched per scene, read as records (no dataset per solve, except those with fields).
"""

from granmod import io
from granmod.errors import ReadError
from granmod.study import dataset
from granmod.study.jobs import ResultRecord, read_job_record, read_solves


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


def job_result(path):
    """A job file as a record; one with fields as its dataset (the eqn 75 coefficients)."""
    rec = read_job_record(path)
    if isinstance(rec, ResultRecord) and "normal_displacement" in rec:
        return rec.to_dataset()
    return rec


# PLR0913: waived: the rule's params as keywords
def main(  # noqa: PLR0913
    input, output, *, study_name, jobs, config, packing_keys, packings, loads, scenes, solves
):
    """Read the job files and the solves files; write the study dataset."""
    read = {
        (scene, int(seed)): io.read_packing(p)
        for (scene, seed), p in zip(packing_keys, packings, strict=True)
    }
    results = [job_result(p) for p in jobs] + solves_records(solves)
    ds = dataset.combine(
        results, packings=read, loads=loads, study=study_name, config=config, scenes=scenes
    )
    dataset.write_study(ds, output.study)


if "snakemake" in globals():
    from workflow_support import run_script

    run_script(snakemake, main)  # noqa: F821 - injected by Snakemake's script directive
