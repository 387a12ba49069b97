# The broken inputs of this folder and what `validate-data FILE --images images` (and, for a
# dataset file, `import-snei`) must say of each: exactly one line
#   error: FILE:RECORD: PROBLEM
# (RECORD left out where the problem is the whole file), exit status 2, no traceback, nothing
# written. tests/test_bad_inputs.py runs every entry; try one by hand with
#   python -m socialnav_moe validate-data tests/data/bad/image_1x1.jsonl --images tests/data/bad/images
# `problem` is a fragment of PROBLEM. Each dataset file holds a good record `good-0` first, so
# the line must name the bad record, not the first one.
files:
  - {file: missing_id.jsonl, record: record 2, problem: "missing field 'id'"}
  - {file: id_not_a_string.jsonl, record: record 2, problem: "field 'id' must be a string"}
  - {file: duplicate_id.jsonl, record: good-0, problem: "duplicate id (also record 1)"}
  - {file: missing_image_field.jsonl, record: bad-1, problem: "missing field 'image'"}
  - {file: missing_conversations.jsonl, record: bad-1, problem: "missing field 'conversations'"}
  - {file: unknown_speaker.jsonl, record: bad-1, problem: "unknown speaker 'assistant'"}
  - {file: not_alternating.jsonl, record: bad-1, problem: "turn 4 is from 'human', expected 'gpt'"}
  - {file: ends_with_human.jsonl, record: bad-1, problem: "ends with a 'human' turn"}
  - {file: no_image_token.jsonl, record: bad-1, problem: "has no '<image>' token"}
  - {file: image_token_twice.jsonl, record: bad-1, problem: "turn 1 holds '<image>' 2 times"}
  - {file: image_token_in_later_turn.jsonl, record: bad-1, problem: "turn 3 holds '<image>'"}
  - {file: empty_answer.jsonl, record: bad-1, problem: "turn 4 has an empty value"}
  - {file: turn_kinds_length.jsonl, record: bad-1, problem: "1 entries for 2 human/gpt pairs"}
  - {file: two_action_turns.jsonl, record: bad-1, problem: "2 'action' entries"}
  - {file: no_action_question.jsonl, record: bad-1, problem: "no action turn"}
  - {file: missing_image_file.jsonl, record: bad-1, problem: "image file not found"}
  - {file: absolute_image_path.jsonl, record: bad-1, problem: "is absolute"}
  - {file: image_path_escapes.jsonl, record: bad-1, problem: "escapes the image folder"}
  - {file: symlink_leaves_image_folder.jsonl, record: bad-1, problem: "resolves outside the image folder"}
  - {file: image_1x1.jsonl, record: bad-1, problem: "is 1x1 pixels, smaller than 8x8"}
  - {file: decompression_bomb.jsonl, record: bad-1, problem: "more pixels than the 64-megapixel limit"}
  - {file: truncated_image.jsonl, record: bad-1, problem: "unreadable image"}
  - {file: not_an_image.jsonl, record: bad-1, problem: "unreadable image"}
  - {file: not_utf8_halfway.jsonl, record: line 3, problem: "not UTF-8 text (byte 0xe9)"}
  - {file: malformed_json_line.jsonl, record: line 2, problem: "malformed JSON line"}
  - {file: top_level_not_records.json, record: record 1, problem: "missing field 'id'"}
  - {file: empty_file.jsonl, record: null, problem: "no records"}

# Made by the test in a temporary folder (too big to commit): a dataset of good.jsonl's first
# record with one change.
generated:
  - {name: huge_turn, what: "one answer of 10 MB", record: good-0, problem: "more than the limit of 100,000"}
  - {name: many_turns, what: "a dialogue of 10,000 turns", record: good-0, problem: "more than the limit of 200"}

# config.yaml with one change (`set`: dotted key -> value), given to validate-data as --config
# (or to import-snei, with the paper profile's snei settings pointing at this folder).
configs:
  - {name: wrong_type, set: {profiles.smoke.data.n_train: many}, record: profiles.smoke.data.n_train,
     problem: "'many' is not of type 'integer'"}
  - {name: unknown_ablation_key, set: {ablations.table3_slm.0.experts: 4}, record: ablations.table3_slm.0,
     problem: "Additional properties are not allowed ('experts' was unexpected)"}
  - {name: empty_test_split, set: {profiles.paper.data.snei.n_test: 0}, record: profiles.paper.data.snei.n_test,
     problem: "0 is less than the minimum of 1"}
  - {name: empty_test_ids, import: true, set: {profiles.paper.data.snei.test_ids: empty_test_ids.txt},
     record: null, problem: "no test ids"}
