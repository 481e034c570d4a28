//! The skeleton every table-writing stage shares (`ingest`, `embed`, `te-filter`, `cluster`, `graph`): refuse an
//! output that is one of the command's inputs, report the outputs up to date when each already holds the content
//! hash these inputs and settings give (and its manifest entry and bytes agree), or else do the work; and the one
//! [`Outcome`] they all report.

use std::path::{Path, PathBuf};

use super::{Provenance, Result, check_not_inputs, up_to_date};

/// What a table-writing stage did.
#[derive(Debug)]
pub enum Outcome<W> {
    /// It wrote its tables; `W` is what the stage reports of them.
    Written(W),
    /// Its tables already hold these inputs and settings; nothing was done. `path` is what the stage names
    /// (its table, or its directory for several), `provenance` the first table's.
    UpToDate {
        path: PathBuf,
        provenance: Provenance,
    },
}

impl<W> Outcome<W> {
    /// What was written, if anything.
    pub fn written(self) -> Option<W> {
        match self {
            Self::Written(w) => Some(w),
            Self::UpToDate { .. } => None,
        }
    }
}

/// The check before a stage's work: an error if any of `outputs` (each table with the provenance it would
/// record) is one of `inputs`; then, unless `force`, [`Outcome::UpToDate`] naming `report` when every output is
/// up to date, and `None` when the stage has to run.
pub fn current<W>(
    outputs: &[(&Path, &Provenance)],
    inputs: &[&Path],
    force: bool,
    report: &Path,
) -> Result<Option<Outcome<W>>> {
    let paths: Vec<&Path> = outputs.iter().map(|(p, _)| *p).collect();
    check_not_inputs(&paths, inputs)?;
    if force {
        return Ok(None);
    }
    let mut first = None;
    for (path, prov) in outputs {
        let Some(found) = up_to_date(path, &prov.content_hash) else {
            return Ok(None);
        };
        first.get_or_insert(found);
    }
    Ok(first.map(|provenance| Outcome::UpToDate {
        path: report.to_path_buf(),
        provenance,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::artifact::{self, schema};
    use arrow_array::{Int64Array, RecordBatch};
    use std::collections::BTreeMap;
    use std::sync::Arc;

    fn write(path: &Path, prov: Provenance) {
        let batch = RecordBatch::try_from_iter([(
            "x",
            Arc::new(Int64Array::from(vec![1i64, 2, 3])) as arrow_array::ArrayRef,
        )])
        .unwrap();
        artifact::write_table(path, batch.schema(), &[batch], prov).unwrap();
    }

    fn prov(setting: u32) -> Provenance {
        Provenance::new(schema::TE, &setting, BTreeMap::new())
    }

    #[test]
    fn outputs_are_current_only_when_every_one_holds_its_hash_and_never_when_forced() {
        let dir = tempfile::tempdir().unwrap();
        let (a, b) = (dir.path().join("a.parquet"), dir.path().join("b.parquet"));
        let (pa, pb) = (prov(1), prov(2));
        let none = |o: Option<Outcome<()>>| o.is_none();
        assert!(none(
            current(&[(&a, &pa), (&b, &pb)], &[], false, dir.path()).unwrap()
        ));
        write(&a, prov(1));
        assert!(none(
            current(&[(&a, &pa), (&b, &pb)], &[], false, dir.path()).unwrap()
        ));
        write(&b, prov(2));
        match current::<()>(&[(&a, &pa), (&b, &pb)], &[], false, dir.path()).unwrap() {
            Some(Outcome::UpToDate { path, provenance }) => {
                assert_eq!(path, dir.path());
                assert_eq!(provenance.content_hash, pa.content_hash);
            }
            other => panic!("{other:?}"),
        }
        assert!(none(
            current(&[(&a, &pa), (&b, &pb)], &[], true, dir.path()).unwrap()
        ));
        // other settings: another hash
        assert!(none(current(&[(&a, &prov(3))], &[], false, &a).unwrap()));
        // an output that is an input is refused, forced or not
        for force in [false, true] {
            let e = current::<()>(&[(&a, &pa)], &[&a], force, &a).unwrap_err();
            assert!(e.to_string().contains("is the input"), "{e}");
        }
    }
}
