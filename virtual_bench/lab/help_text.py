"""The CLI's help epilogs: examples, the camera URL and the threshold syntax, which
argparse's one line per flag cannot hold. Text only; `lab.cli` attaches it."""

THRESHOLD = """\
threshold (the field's analysis string, SPEC 4): 't [symbol] [N [>|<]] [max eccentricity]'
  t, then its symbol (none means '*'):  '*' absolute   '%' min + t% of (max - min)
      '#' average + t% of (max - average) (default '10 #')   '$' average + t
      '&' median + t   '@' min + t
  N >   keep spots of at least N pixels ('>' may be left out);  N <  at most N pixels
  max eccentricity: the largest axis ratio (major / minor) of a spot's moment ellipse
  (below 1: no limit); --max-ellipse-eccentricity is this lab's own filter, 0..1"""

CAMERA_URL = """\
camera URL (a real BCAM through the LWDAQ System Server, SPEC 4):
  lwdaq://HOST:PORT?driver=IP[:PORT]&socket=N&element=N&source_socket=N&flash=S
          &elements=5:1,6:2,7:3,8:4&threshold=T&timeout=S&id=NAME&sensor=TC255P|ICX424
  driver= is required (no silent default address); elements maps source id to LED element;
  timeout 0.1-600 s; replay:DIR replays a session's images; simulated is the virtual bench"""

CALIBRATE = f"""\
examples:
  bcam-lab calibrate --out runs/default                 the main job on the default bench
  bcam-lab calibrate --out runs/q --quick --errors none,spot_noise
  bcam-lab calibrate --out runs/default --resume        go on after an interruption
  bcam-lab calibrate --camera "lwdaq://127.0.0.1:1090?driver=127.0.0.1" --positioner \\
      standin --apparatus runs/block/apparatus.txt --append-to lab.db --out runs/c41

{CAMERA_URL}

exit codes: 0 done, 1 a runtime or hardware fault, 2 bad input (nothing written),
3 --strict and the verdict FAILs, 130 interrupted (the images are kept: --resume)"""

SPOTS = f"""\
examples:
  bcam-lab spots images/*.daq --num-spots 1
  bcam-lab spots BCAM_tape.gif --threshold "50 %" --json

{THRESHOLD}"""
