#!/usr/bin/env python3
"""Writes a Unity .meta file for every asset of the package that lacks one.

A package installed from git (or a registry) is read-only, so Unity cannot create .meta files
itself and ignores assets without one. GUIDs derive from the package-relative path, so
re-running this is stable. Folders ending in ~ (Samples~, Tools~) are not imported by Unity.
Run after adding a file: python3 Tools~/make_meta.py
"""
import hashlib
import os

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

IMPORTERS = {
    ".cs": "MonoImporter:\n  externalObjects: {}\n  serializedVersion: 2\n  defaultReferences: []\n"
           "  executionOrder: 0\n  icon: {instanceID: 0}\n  userData: \n  assetBundleName: \n  assetBundleVariant: \n",
    ".asmdef": "AssemblyDefinitionImporter:\n  externalObjects: {}\n  userData: \n  assetBundleName: \n  assetBundleVariant: \n",
    ".json": "PackageManifestImporter:\n  externalObjects: {}\n  userData: \n  assetBundleName: \n  assetBundleVariant: \n",
    ".md": "TextScriptImporter:\n  externalObjects: {}\n  userData: \n  assetBundleName: \n  assetBundleVariant: \n",
}
DEFAULT = "DefaultImporter:\n  externalObjects: {}\n  userData: \n  assetBundleName: \n  assetBundleVariant: \n"


def guid(rel):
    return hashlib.md5(("com.facecast.receiver/" + rel).encode()).hexdigest()


def write(path, body):
    rel = os.path.relpath(path, ROOT).replace(os.sep, "/")
    meta = path + ".meta"
    if os.path.exists(meta):
        return
    with open(meta, "w", newline="\n") as f:
        f.write("fileFormatVersion: 2\nguid: %s\n%s" % (guid(rel), body))
    print("wrote", os.path.relpath(meta, ROOT))


for dirpath, dirnames, filenames in os.walk(ROOT):
    dirnames[:] = sorted(d for d in dirnames if not d.endswith("~") and not d.startswith("."))
    for d in dirnames:
        write(os.path.join(dirpath, d), "folderAsset: yes\n" + DEFAULT)
    for name in sorted(filenames):
        if name.endswith(".meta") or name.startswith("."):
            continue
        ext = os.path.splitext(name)[1]
        if name == "package.json":
            body = IMPORTERS[".json"]
        elif ext == ".json":
            body = "TextScriptImporter:\n  externalObjects: {}\n  userData: \n  assetBundleName: \n  assetBundleVariant: \n"
        else:
            body = IMPORTERS.get(ext, DEFAULT)
        write(os.path.join(dirpath, name), body)
