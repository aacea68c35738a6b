"""Checks a KITTI manual-download folder against the Eigen split lists.

    python -m data_pipelines.kitti.validate --root /data/kitti [--split test] [--list 5]

Reports, per split, how many listed images, calibrations and ground-truth maps are present or
missing (with the first few paths), which drives or dates are present but in no list, and the
archives to download for what is missing. Exits with status 1 when something is missing.
"""

from __future__ import annotations

import argparse
import dataclasses
import pathlib

from data_pipelines.kitti.layout import (
    ANNOTATED_DEPTH_URL,
    SPLIT_FILES,
    KittiLayout,
    archive_urls,
    packaged_split_file,
    read_split_file,
)
from ed_jax import cli


@dataclasses.dataclass
class SplitReport:
    """What one split list finds under the root."""

    split: str
    split_file: str
    listed: int = 0
    images_found: int = 0
    images_missing: list = dataclasses.field(default_factory=list)
    dates_missing: list = dataclasses.field(default_factory=list)
    listed_with_groundtruth: int = 0
    groundtruth_found: int = 0
    groundtruth_missing: list = dataclasses.field(default_factory=list)
    fallback_depth: int = 0  # frames without annotated depth that have a raw scan instead

    @property
    def complete(self) -> bool:
        return not (self.images_missing or self.dates_missing or self.groundtruth_missing)


@dataclasses.dataclass
class ValidationReport:
    root: str
    splits: list
    extra_drives: list
    extra_dates: list
    downloads: dict  # archive name → URL

    @property
    def complete(self) -> bool:
        return all(s.complete for s in self.splits)


def validate(root, split_files: dict | None = None) -> ValidationReport:
    """Compares the folder `root` with the split lists.

    Args:
      root: the manual-download folder (see `data_pipelines.kitti.layout`).
      split_files: split name → list file (default: the shipped Eigen train and test lists).

    Returns:
      ValidationReport.
    """
    layout = KittiLayout(root)
    split_files = split_files or {s: str(packaged_split_file(s)) for s in SPLIT_FILES}
    urls = archive_urls()
    downloads: dict[str, str] = {}
    referenced_drives: set[tuple[str, str]] = set()
    reports = []
    for split, path in split_files.items():
        entries = read_split_file(path)
        report = SplitReport(split=split, split_file=str(path), listed=len(entries))
        checked_dates: dict[str, bool] = {}
        for entry in entries:
            referenced_drives.add((entry.date, entry.drive))
            if entry.date not in checked_dates:
                present = (layout.calibration_dir(entry) / "calib_cam_to_cam.txt").is_file()
                present &= (layout.calibration_dir(entry) / "calib_velo_to_cam.txt").is_file()
                checked_dates[entry.date] = present
                if not present:
                    report.dates_missing.append(entry.date)
                    name = f"{entry.date}_calib"
                    downloads[name] = urls.get(name, "(not in the archive list)")
            if layout.image(entry).is_file():
                report.images_found += 1
            else:
                report.images_missing.append(str(layout.image(entry)))
                downloads[entry.drive] = urls.get(entry.drive, "(not in the archive list)")
            if entry.groundtruth is not None:
                report.listed_with_groundtruth += 1
                if layout.annotated_depth(entry) is not None:
                    report.groundtruth_found += 1
                else:
                    report.groundtruth_missing.append(entry.groundtruth)
                    downloads["data_depth_annotated"] = ANNOTATED_DEPTH_URL
                    kind, _ = layout.depth(entry, "auto")
                    report.fallback_depth += kind != "none"
        reports.append(report)

    extra_drives, extra_dates = [], []
    referenced_dates = {date for date, _ in referenced_drives}
    if layout.raw.is_dir():
        for date_dir in sorted(p for p in layout.raw.iterdir() if p.is_dir()):
            if not _looks_like_date(date_dir.name):
                continue
            if date_dir.name not in referenced_dates:
                extra_dates.append(date_dir.name)
            for drive_dir in sorted(p for p in date_dir.iterdir() if p.is_dir()):
                if (date_dir.name, drive_dir.name) not in referenced_drives:
                    extra_drives.append(f"{date_dir.name}/{drive_dir.name}")
    return ValidationReport(str(layout.root), reports, extra_drives, extra_dates, downloads)


def _looks_like_date(name: str) -> bool:
    parts = name.split("_")
    return len(parts) == 3 and all(p.isdigit() for p in parts)


def format_report(report: ValidationReport, max_list: int = 5) -> str:
    """Human-readable text of a report, with at most `max_list` paths per list."""
    lines = [f"KITTI Eigen check of {report.root}"]

    def listing(title, items):
        if items:
            lines.append(f"    {title} (first {min(max_list, len(items))} of {len(items)}):")
            lines.extend(f"      {item}" for item in items[:max_list])

    for s in report.splits:
        lines.append(f"split {s.split}: {s.listed} frames listed in {s.split_file}")
        lines.append(f"  images: {s.images_found} found, {len(s.images_missing)} missing")
        listing("missing images", s.images_missing)
        if s.dates_missing:
            lines.append(f"  calibration missing for dates: {', '.join(s.dates_missing)}")
        lines.append(
            f"  annotated depth: {s.groundtruth_found} found, {len(s.groundtruth_missing)} "
            f"missing (of {s.listed_with_groundtruth} frames listed with ground truth)"
        )
        listing("missing ground truth", s.groundtruth_missing)
        if s.fallback_depth:
            lines.append(
                f"  {s.fallback_depth} frames without annotated depth have a raw scan (used "
                "by depth_source='auto'; not the benchmark ground truth)"
            )
    if report.extra_dates:
        lines.append(f"extra dates (in no split list): {', '.join(report.extra_dates)}")
    if report.extra_drives:
        lines.append(f"extra drives (in no split list): {len(report.extra_drives)}")
        lines.extend(f"  {d}" for d in report.extra_drives[:max_list])
    if report.downloads:
        lines.append("to download:")
        lines.extend(f"  {name}: {url}" for name, url in sorted(report.downloads.items()))
    lines.append("complete" if report.complete else "INCOMPLETE")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--root", required=True, help="the KITTI manual-download folder")
    parser.add_argument("--split", choices=[*SPLIT_FILES, "all"], default="all")
    parser.add_argument("--split-file", help="check this list instead of the shipped ones")
    parser.add_argument("--list", type=cli.positive_int, default=5, help="paths shown per list")
    args = parser.parse_args(argv)
    if not pathlib.Path(args.root).is_dir():
        parser.error(f"--root {args.root} is not a directory")
    if args.split_file:
        split_files = {pathlib.Path(args.split_file).stem: args.split_file}
    elif args.split == "all":
        split_files = None
    else:
        split_files = {args.split: str(packaged_split_file(args.split))}
    report = validate(args.root, split_files)
    print(format_report(report, args.list))
    return 0 if report.complete else 1


if __name__ == "__main__":
    cli.run(main)
